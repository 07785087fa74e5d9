// The exception a cancelled estimate ends with (see EstimateOptions::interrupted).
#pragma once

#include <stdexcept>

#include "nglo_rt/export.h"

namespace nglo {

class NGLO_API Cancelled : public std::runtime_error {
 public:
  Cancelled() : std::runtime_error("cancelled") {}
};

}  // namespace nglo
