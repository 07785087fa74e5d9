/* Symbol visibility for libnglo_rt: everything is hidden unless marked NGLO_API. */
#ifndef NGLO_RT_EXPORT_H
#define NGLO_RT_EXPORT_H

#if defined(_WIN32)
#  if defined(NGLO_RT_BUILDING)
#    define NGLO_API __declspec(dllexport)
#  else
#    define NGLO_API __declspec(dllimport)
#  endif
#else
#  define NGLO_API __attribute__((visibility("default")))
#endif

#endif
