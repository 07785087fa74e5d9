# nglo_rt._core: the thin pybind11 module; it links the same libnglo_rt the C++ users get.
find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pybind11 CONFIG REQUIRED)

pybind11_add_module(_core MODULE core_module.cpp)
target_link_libraries(_core PRIVATE nglo_rt::nglo_rt)
# _core.so sits in site-packages/nglo_rt/, the library in site-packages/nglo_rt/lib/.
set_target_properties(_core PROPERTIES INSTALL_RPATH "$ORIGIN/${CMAKE_INSTALL_LIBDIR}")
install(TARGETS _core LIBRARY DESTINATION .)
