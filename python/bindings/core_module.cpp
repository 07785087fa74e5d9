// nglo_rt._core: binds libnglo_rt's C++ API. Inputs arrive validated and converted by the Python
// layer (C-contiguous float64); the GIL is released while C++ runs.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <cstdint>
#include <memory>
#include <stdexcept>

#include "nglo_rt/knn.hpp"
#include "nglo_rt/nglo_rt.h"
#include "nglo_rt/pca.hpp"

namespace py = pybind11;

namespace {

using Points = py::array_t<double, py::array::c_style | py::array::forcecast>;

std::size_t rows_of(const Points& a, const char* name) {
  if (a.ndim() != 2 || a.shape(1) != 3)
    throw std::invalid_argument(std::string(name) + " must have shape (N, 3)");
  return static_cast<std::size_t>(a.shape(0));
}

// Runs a kNN query into fresh (m, k) arrays.
template <class Query>
py::tuple knn_into_arrays(std::size_t m, std::size_t k, Query&& query) {
  py::array_t<std::int64_t> indices({static_cast<py::ssize_t>(m), static_cast<py::ssize_t>(k)});
  py::array_t<float> distances({static_cast<py::ssize_t>(m), static_cast<py::ssize_t>(k)});
  std::int64_t* ip = indices.mutable_data();
  float* dp = distances.mutable_data();
  {
    py::gil_scoped_release release;
    query(ip, dp);
  }
  return py::make_tuple(indices, distances);
}

}  // namespace

PYBIND11_MODULE(_core, m) {
  m.doc() = "Compiled core of nglo_rt (binds libnglo_rt). Use the functions in nglo_rt instead.";
  m.attr("__version__") = nglo_version();
  m.def("resolve_threads", &nglo::resolve_threads, py::arg("requested"));

  py::class_<nglo::KnnIndex>(m, "KnnIndex")
      .def(py::init([](const Points& points) {
             const std::size_t n = rows_of(points, "points");
             const double* p = points.data();
             py::gil_scoped_release release;
             return std::make_unique<nglo::KnnIndex>(p, n);
           }),
           py::arg("points"))
      .def("__len__", &nglo::KnnIndex::size)
      .def(
          "query",
          [](const nglo::KnnIndex& self, const Points& queries, std::size_t k, int num_threads) {
            const std::size_t m = rows_of(queries, "queries");
            const double* q = queries.data();
            return knn_into_arrays(m, k, [&](std::int64_t* ip, float* dp) {
              self.query(q, m, k, num_threads, ip, dp);
            });
          },
          py::arg("queries"), py::arg("k"), py::arg("num_threads"))
      .def(
          "query_self",
          [](const nglo::KnnIndex& self, std::size_t k, int num_threads) {
            return knn_into_arrays(self.size(), k, [&](std::int64_t* ip, float* dp) {
              self.query_self(k, num_threads, ip, dp);
            });
          },
          py::arg("k"), py::arg("num_threads"));

  m.def(
      "pca_normals",
      [](const nglo::KnnIndex& index, std::size_t k, int num_threads) {
        py::array_t<float> normals({static_cast<py::ssize_t>(index.size()), py::ssize_t{3}});
        float* out = normals.mutable_data();
        {
          py::gil_scoped_release release;
          nglo::pca_normals(index, k, num_threads, out);
        }
        return normals;
      },
      py::arg("index"), py::arg("k"), py::arg("num_threads"));
}
