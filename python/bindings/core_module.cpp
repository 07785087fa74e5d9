// nglo_rt._core: binds libnglo_rt's C++ API. Inputs arrive validated and converted by the Python
// layer (C-contiguous float64); the GIL is released while C++ runs.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cstdint>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "nglo_rt/estimator.hpp"
#include "nglo_rt/gvo.hpp"
#include "nglo_rt/knn.hpp"
#include "nglo_rt/nglo_rt.h"
#include "nglo_rt/ngl.hpp"
#include "nglo_rt/pca.hpp"
#include "nglo_rt/scales.hpp"
#include "nglo_rt/tiled.hpp"

namespace py = pybind11;

namespace {

using Points = py::array_t<double, py::array::c_style | py::array::forcecast>;
using Floats = py::array_t<float, py::array::c_style | py::array::forcecast>;

nglo::MlpShape mlp_shape(int width, int depth) {
  nglo::MlpShape s;
  s.width = width;
  s.depth = depth;
  return s;
}

const float* checked_params(const Floats& params, const nglo::MlpShape& s) {
  if (params.ndim() != 1 || static_cast<std::size_t>(params.shape(0)) != s.parameter_count())
    throw std::invalid_argument("params must be a flat array of " +
                                std::to_string(s.parameter_count()) + " floats");
  return params.data();
}

std::size_t rows3(const Floats& a, const char* name) {
  if (a.ndim() != 2 || a.shape(1) != 3)
    throw std::invalid_argument(std::string(name) + " must have shape (M, 3)");
  return static_cast<std::size_t>(a.shape(0));
}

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

nglo::Orient orient_of(const std::string& name) {
  if (name == "auto") return nglo::Orient::Auto;
  if (name == "outward") return nglo::Orient::Outward;
  if (name == "direction") return nglo::Orient::Direction;
  if (name == "viewpoint") return nglo::Orient::Viewpoint;
  throw std::invalid_argument("orient must be auto, outward, direction or viewpoint, got " + name);
}

// Ctrl-C while C++ runs: the core polls this on the calling thread; Python's pending
// KeyboardInterrupt (or other signal exception) is raised once the core has stopped.
bool python_signal_pending() {
  py::gil_scoped_acquire gil;
  return PyErr_CheckSignals() != 0;
}

// Runs f with the GIL released; when the core stopped for Ctrl-C (Cancelled), Python's pending
// KeyboardInterrupt (set by python_signal_pending) is raised instead.
template <class F>
auto without_gil(F&& f) {
  try {
    py::gil_scoped_release release;
    return f();
  } catch (const nglo::Cancelled&) {
    if (PyErr_Occurred()) throw py::error_already_set();
    throw;
  }
}

py::dict info_dict(const nglo::EstimateInfo& r) {
  py::dict info;
  info["side"] = nglo::side_rule_name(r.side);
  info["closed"] = r.closed;
  info["parity_checked"] = r.parity_checked;
  info["scattered"] = r.ngl.parity_scattered;
  info["rays_decided"] = r.rays_decided;
  info["vertical_share"] = r.vertical_share;
  info["turned"] = r.turned;
  info["sheet_turned"] = r.sheet_turned;
  info["tiles"] = r.tiles;
  info["largest_tile"] = r.largest_tile;
  info["tiles_turned"] = r.tiles_turned;
  info["ngl_flipped"] = r.ngl.flipped;
  info["outward_vote"] = r.ngl.outward_vote;
  info["parity_flipped"] = r.ngl.parity_flipped;
  info["first_loss"] = r.ngl.first_loss;
  info["last_loss"] = r.ngl.last_loss;
  py::dict sec;
  sec["index"] = r.seconds.index;
  sec["ngl_neighbours"] = r.ngl.seconds.neighbours;
  sec["ngl_queries"] = r.ngl.seconds.queries;
  sec["ngl_fit"] = r.ngl.seconds.fit;
  sec["ngl_field"] = r.ngl.seconds.field;
  sec["ngl_side"] = r.ngl.seconds.side;
  sec["gvo_fits"] = r.seconds.gvo_fits;
  sec["gvo_network"] = r.seconds.gvo_network;
  sec["side_rule"] = r.seconds.side;
  sec["total"] = r.seconds.total;
  info["seconds"] = sec;
  return info;
}

// The options of an estimate as the Python layer passes them (viewpoints: None or (V, 3) float64,
// kept alive by `vp`).
nglo::EstimateOptions estimate_options(std::uint64_t seed, const std::string& orient,
                                       const std::vector<double>& direction,
                                       const py::object& viewpoints, std::size_t tile_points,
                                       Points& vp) {
  nglo::EstimateOptions o;
  o.seed = seed;
  o.tile_points = tile_points;
  o.orient = orient_of(orient);
  if (direction.size() != 3) throw std::invalid_argument("direction must have 3 components");
  std::copy(direction.begin(), direction.end(), o.direction);
  if (!viewpoints.is_none()) {
    vp = viewpoints.cast<Points>();
    o.viewpoints = vp.data();
    o.viewpoint_count = rows_of(vp, "viewpoints");
  }
  o.interrupted = python_signal_pending;
  return o;
}

py::tuple estimate(const nglo::Estimator& self, const Points& points, std::uint64_t seed,
                   const std::string& orient, const std::vector<double>& direction,
                   py::object viewpoints, bool with_confidence, std::size_t tile_points) {
  const std::size_t n = rows_of(points, "points");
  Points vp;
  const nglo::EstimateOptions o =
      estimate_options(seed, orient, direction, viewpoints, tile_points, vp);
  const auto rows = static_cast<py::ssize_t>(n);
  py::array_t<float> normals({rows, py::ssize_t{3}});
  py::array_t<float> confidence(with_confidence ? rows : 0);
  float* np_ = normals.mutable_data();
  float* cp = with_confidence ? confidence.mutable_data() : nullptr;
  const double* p = points.data();
  const nglo::EstimateInfo r = without_gil([&] { return self.estimate(p, n, o, np_, cp); });
  py::dict info = info_dict(r);
  py::object conf = with_confidence ? py::object(confidence) : py::object(py::none());
  return py::make_tuple(normals, conf, info);
}


// One tile's job as Python holds it: (tile, seed, sheets, refine), plain numbers for any process.
py::tuple job_tuple(const nglo::TileJob& j) { return py::make_tuple(j.tile, j.seed, j.sheets, j.refine); }

nglo::TileJob job_of(const py::tuple& t) {
  if (t.size() != 4) throw std::invalid_argument("a tile job is (tile, seed, sheets, refine)");
  nglo::TileJob j;
  j.tile = t[0].cast<std::size_t>();
  j.seed = t[1].cast<std::uint64_t>();
  j.sheets = t[2].cast<bool>();
  j.refine = t[3].cast<bool>();
  return j;
}

py::dict report_dict(const nglo::TileReport& r) {
  py::dict d;
  d["points"] = r.points;
  d["sheet_turned"] = r.sheet_turned;
  d["index"] = r.index;
  d["gvo_fits"] = r.gvo_fits;
  d["gvo_network"] = r.gvo_network;
  d["ngl"] = py::make_tuple(r.ngl.neighbours, r.ngl.queries, r.ngl.fit, r.ngl.field, r.ngl.side);
  return d;
}

nglo::TileReport report_of(const py::dict& d) {
  nglo::TileReport r;
  r.points = d["points"].cast<std::size_t>();
  r.sheet_turned = d["sheet_turned"].cast<std::size_t>();
  r.index = d["index"].cast<double>();
  r.gvo_fits = d["gvo_fits"].cast<double>();
  r.gvo_network = d["gvo_network"].cast<double>();
  const auto s = d["ngl"].cast<std::vector<double>>();
  if (s.size() != 5) throw std::invalid_argument("a tile report's ngl seconds are 5 numbers");
  r.ngl.neighbours = s[0], r.ngl.queries = s[1], r.ngl.fit = s[2], r.ngl.field = s[3];
  r.ngl.side = s[4];
  return r;
}

py::array_t<std::uint32_t> rows_array(const std::vector<std::uint32_t>& v) {
  py::array_t<std::uint32_t> a(static_cast<py::ssize_t>(v.size()));
  std::copy(v.begin(), v.end(), a.mutable_data());
  return a;
}

// An array the caller gives to be written in place (a memory map of a file, say): float32,
// C-contiguous, writable and of this shape, or std::invalid_argument (never a silent copy).
py::array_t<float> output_array(const py::object& a, const std::vector<py::ssize_t>& shape,
                                const char* name) {
  const std::string what = std::string(name) + " must be a writable C-contiguous float32 array";
  if (!py::isinstance<py::array>(a)) throw std::invalid_argument(what);
  const auto arr = py::reinterpret_borrow<py::array>(a);
  if (!arr.dtype().is(py::dtype::of<float>()) || !(arr.flags() & py::array::c_style) ||
      !arr.writeable())
    throw std::invalid_argument(what);
  bool same = arr.ndim() == static_cast<py::ssize_t>(shape.size());
  for (std::size_t d = 0; same && d < shape.size(); ++d) same = arr.shape(d) == shape[d];
  if (!same)
    throw std::invalid_argument(std::string(name) + " must have shape (" +
                                std::to_string(shape[0]) + (shape.size() > 1 ? ", 3)" : ",)"));
  return py::array_t<float>(py::reinterpret_borrow<py::object>(a));
}

// A reconciliation with the arrays it writes into and the cloud it reads, kept alive together.
struct Reconciliation {
  nglo::TiledPlan plan;
  Points points;
  py::array_t<float> normals, confidence;
  bool with_confidence = false, finished = false;
  std::unique_ptr<nglo::TileReconciler> reconciler;

  void check_open() const {
    if (finished) throw std::invalid_argument("this reconciliation has finished");
  }
};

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

  {
    const nglo::GvoOptions g;  // runtime settings, single-sourced in C++
    py::dict gd;
    gd["scales"] = std::vector<std::size_t>(nglo::kScales, nglo::kScales + nglo::kScaleCount);
    std::vector<std::size_t> jets;
    for (std::size_t j = 0; j < nglo::kJetCount; ++j) jets.push_back(nglo::kScales[nglo::kJetScale[j]]);
    gd["jet_scales"] = jets;
    gd["candidates"] = nglo::kCandidateCount;
    gd["features"] = nglo::kScaleFeatures;
    gd["chunk"] = g.chunk;
    m.attr("GVO_DEFAULTS") = gd;
  }

  m.def(
      "multiscale_pca_normals",
      [](const nglo::KnnIndex& index, std::vector<std::size_t> ks, int num_threads) {
        nglo::check_scales(ks.data(), ks.size(), index.size());
        py::array_t<float> normals({static_cast<py::ssize_t>(index.size()), py::ssize_t{3}});
        float* out = normals.mutable_data();
        {
          py::gil_scoped_release release;
          nglo::multiscale_pca_normals(index, ks.data(), ks.size(), num_threads, out);
        }
        return normals;
      },
      py::arg("index"), py::arg("ks"), py::arg("num_threads"));
  m.def(
      "scale_fits",
      [](const nglo::KnnIndex& index, py::object rows, const Floats& guides, int num_threads) {
        if (rows3(guides, "guides") != index.size())
          throw std::invalid_argument("guides must have one row per indexed point");
        py::array_t<std::int64_t, py::array::c_style | py::array::forcecast> r;
        const std::int64_t* rp = nullptr;
        std::size_t count = index.size();
        if (!rows.is_none()) {
          r = rows.cast<py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>>();
          if (r.ndim() != 1) throw std::invalid_argument("rows must be one-dimensional");
          rp = r.data();
          count = static_cast<std::size_t>(r.shape(0));
        }
        const auto c = static_cast<py::ssize_t>(count);
        const auto S = static_cast<py::ssize_t>(nglo::kCandidateCount);
        py::array_t<float> axes({c, S, py::ssize_t{3}});
        py::array_t<float> features({c, S, static_cast<py::ssize_t>(nglo::kScaleFeatures)});
        float* ap = axes.mutable_data();
        float* fp = features.mutable_data();
        const float* gp = guides.data();
        {
          py::gil_scoped_release release;
          nglo::scale_fits(index, rp, count, gp, num_threads, ap, fp);
        }
        return py::make_tuple(axes, features);
      },
      py::arg("index"), py::arg("rows"), py::arg("guides"), py::arg("num_threads"));
  m.def(
      "blend_axes",
      [](const Floats& axes, const Floats& weights, py::object sides) {
        if (axes.ndim() != 3 || axes.shape(2) != 3 || weights.ndim() != 2 ||
            weights.shape(0) != axes.shape(0) || weights.shape(1) != axes.shape(1))
          throw std::invalid_argument("axes must be (P, S, 3) and weights (P, S)");
        const auto c = axes.shape(0);
        Floats sd;
        const float* sp = nullptr;
        if (!sides.is_none()) {
          sd = sides.cast<Floats>();
          if (rows3(sd, "sides") != static_cast<std::size_t>(c))
            throw std::invalid_argument("sides must have one row per point");
          sp = sd.data();
        }
        py::array_t<float> out({c, py::ssize_t{3}});
        nglo::blend_axes(axes.data(), weights.data(), static_cast<std::size_t>(c),
                         static_cast<std::size_t>(axes.shape(1)), sp, out.mutable_data());
        return out;
      },
      py::arg("axes"), py::arg("weights"), py::arg("sides"));

  m.attr("MAX_THREADS") = nglo::kMaxThreads;
  m.attr("DEFAULT_TILE_POINTS") = nglo::kDefaultTilePoints;
  m.attr("MIN_TILE_POINTS") = nglo::kMinTilePoints;
  m.def("hardware_threads", &nglo::hardware_threads);
  py::register_exception<nglo::Cancelled>(m, "Cancelled", PyExc_RuntimeError);

  py::class_<nglo::Estimator>(m, "Estimator")
      .def(py::init([](const std::string& model_dir, const std::string& onnxruntime_library,
                       int num_threads, bool refine) {
             nglo::EstimatorOptions o;
             o.model_dir = model_dir;
             o.onnxruntime_library = onnxruntime_library;
             o.num_threads = num_threads;
             o.refine = refine;
             py::gil_scoped_release release;
             return std::make_unique<nglo::Estimator>(o);
           }),
           py::arg("model_dir"), py::arg("onnxruntime_library"), py::arg("num_threads"),
           py::arg("refine"))
      .def_property_readonly("num_threads", &nglo::Estimator::num_threads)
      .def_property_readonly("refine", &nglo::Estimator::refine)
      .def_property_readonly("min_points", &nglo::Estimator::min_points)
      .def("estimate", &estimate, py::arg("points"), py::kw_only(), py::arg("seed"),
           py::arg("orient"), py::arg("direction"), py::arg("viewpoints"),
           py::arg("confidence"), py::arg("tile_points") = nglo::kDefaultTilePoints)
      .def(
          "plan_tiles",
          [](const nglo::Estimator& self, const Points& points, std::uint64_t seed,
             const std::string& orient, const std::vector<double>& direction,
             py::object viewpoints, std::size_t tile_points) {
            const std::size_t n = rows_of(points, "points");
            Points vp;
            const nglo::EstimateOptions o =
                estimate_options(seed, orient, direction, viewpoints, tile_points, vp);
            const double* p = points.data();
            return without_gil([&] { return self.plan_tiles(p, n, o); });
          },
          py::arg("points"), py::kw_only(), py::arg("seed"), py::arg("orient"),
          py::arg("direction"), py::arg("viewpoints"), py::arg("tile_points"))
      .def(
          "estimate_tile",
          [](const nglo::Estimator& self, const py::tuple& job, const Points& points,
             bool with_confidence) {
            const nglo::TileJob j = job_of(job);
            const std::size_t m = rows_of(points, "points");
            const auto rows = static_cast<py::ssize_t>(m);
            py::array_t<float> normals({rows, py::ssize_t{3}});
            py::array_t<float> confidence(with_confidence ? rows : 0);
            float* np_ = normals.mutable_data();
            float* cp = with_confidence ? confidence.mutable_data() : nullptr;
            const double* p = points.data();
            const nglo::TileReport r = without_gil(
                [&] { return self.estimate_tile(j, p, m, np_, cp, python_signal_pending); });
            py::object conf = with_confidence ? py::object(confidence) : py::object(py::none());
            return py::make_tuple(normals, conf, report_dict(r));
          },
          py::arg("job"), py::arg("points"), py::kw_only(), py::arg("confidence"));

  py::class_<nglo::TiledPlan>(m, "TiledPlan")
      .def_property_readonly("points", &nglo::TiledPlan::points)
      .def_property_readonly("tiles", &nglo::TiledPlan::tiles)
      .def("job", [](const nglo::TiledPlan& self, std::size_t t) { return job_tuple(self.job(t)); },
           py::arg("tile"))
      .def(
          "tile_rows",
          [](const nglo::TiledPlan& self, std::size_t t, const Points& points) {
            if (rows_of(points, "points") != self.points())
              throw std::invalid_argument("points must be the plan's cloud of " +
                                          std::to_string(self.points()) + " points");
            std::vector<std::uint32_t> own, margin;
            const double* p = points.data();
            {
              py::gil_scoped_release release;
              self.tile_rows(t, p, own, margin);
            }
            return py::make_tuple(rows_array(own), rows_array(margin));
          },
          py::arg("tile"), py::arg("points"))
      .def_property_readonly("info", [](const nglo::TiledPlan& self) { return info_dict(self.info()); })
      .def("to_bytes",
           [](const nglo::TiledPlan& self) {
             const std::vector<std::uint8_t> b = self.to_bytes();
             return py::bytes(reinterpret_cast<const char*>(b.data()), b.size());
           })
      .def_static("from_bytes",
                  [](const py::bytes& data) {
                    const std::string b = data;
                    return nglo::TiledPlan::from_bytes(
                        reinterpret_cast<const std::uint8_t*>(b.data()), b.size());
                  },
                  py::arg("data"))
      .def(py::pickle(
          [](const nglo::TiledPlan& self) {
            const std::vector<std::uint8_t> b = self.to_bytes();
            return py::make_tuple(py::bytes(reinterpret_cast<const char*>(b.data()), b.size()));
          },
          [](const py::tuple& state) {
            if (state.size() != 1) throw std::invalid_argument("not a pickled TiledPlan");
            const std::string b = state[0].cast<py::bytes>();
            return nglo::TiledPlan::from_bytes(reinterpret_cast<const std::uint8_t*>(b.data()),
                                               b.size());
          }));

  py::class_<Reconciliation>(m, "TileReconciler")
      .def(py::init([](const nglo::TiledPlan& plan, const Points& points, bool confidence,
                       const py::object& out, const py::object& confidence_out) {
             if (rows_of(points, "points") != plan.points())
               throw std::invalid_argument("points must be the plan's cloud of " +
                                           std::to_string(plan.points()) + " points");
             auto r = std::make_unique<Reconciliation>();
             const auto n = static_cast<py::ssize_t>(plan.points());
             r->plan = plan;
             r->points = points;
             r->normals = out.is_none() ? py::array_t<float>({n, py::ssize_t{3}})
                                        : output_array(out, {n, 3}, "out");
             if (confidence_out.is_none() || !confidence)
               r->confidence = py::array_t<float>(confidence ? n : 0);
             else
               r->confidence = output_array(confidence_out, {n}, "confidence_out");
             r->with_confidence = confidence;
             r->reconciler = std::make_unique<nglo::TileReconciler>(
                 plan, r->points.data(), r->normals.mutable_data(),
                 confidence ? r->confidence.mutable_data() : nullptr);
             return r;
           }),
           py::arg("plan"), py::arg("points"), py::arg("confidence"), py::kw_only(),
           py::arg("out") = py::none(), py::arg("confidence_out") = py::none())
      .def_property_readonly("added",
                             [](const Reconciliation& self) { return self.reconciler->added(); })
      .def(
          "add",
          [](Reconciliation& self, std::size_t tile, const Floats& normals, py::object confidence,
             const py::dict& report) {
            self.check_open();
            const std::size_t m = rows3(normals, "normals");
            Floats conf;
            const float* cp = nullptr;
            if (!confidence.is_none()) {
              conf = confidence.cast<Floats>();
              if (conf.ndim() != 1) throw std::invalid_argument("confidence must be 1-dimensional");
              cp = conf.data();
            }
            const nglo::TileReport r = report_of(report);
            const float* np_ = normals.data();
            if (cp != nullptr && static_cast<std::size_t>(conf.shape(0)) != self.plan.own_points(tile))
              throw std::invalid_argument("confidence must have one value per point tile " +
                                          std::to_string(tile) + " owns (" +
                                          std::to_string(self.plan.own_points(tile)) + ")");
            py::gil_scoped_release release;
            // The reconciler checks m against the tile; the confidence covers its own points.
            self.reconciler->add(tile, np_, m, cp, r);
          },
          py::arg("tile"), py::arg("normals"), py::arg("confidence"), py::arg("report"))
      .def(
          "finish",
          [](Reconciliation& self, const nglo::Estimator& estimator, std::uint64_t seed,
             const std::string& orient, const std::vector<double>& direction,
             py::object viewpoints, std::size_t tile_points) {
            self.check_open();
            Points vp;
            const nglo::EstimateOptions o =
                estimate_options(seed, orient, direction, viewpoints, tile_points, vp);
            const nglo::EstimateInfo r =
                without_gil([&] { return self.reconciler->finish(estimator, o); });
            self.finished = true;
            py::object conf = self.with_confidence ? py::object(self.confidence) : py::none();
            return py::make_tuple(self.normals, conf, info_dict(r));
          },
          py::arg("estimator"), py::kw_only(), py::arg("seed"), py::arg("orient"),
          py::arg("direction"), py::arg("viewpoints"), py::arg("tile_points"));

  py::class_<nglo::GvoRefiner>(m, "GvoRefiner")
      .def(py::init([](const std::string& model_dir, const std::string& onnxruntime_library,
                       int num_threads) {
             nglo::GvoOptions o;
             o.model_dir = model_dir;
             o.onnxruntime_library = onnxruntime_library;
             py::gil_scoped_release release;
             return std::make_unique<nglo::GvoRefiner>(o, num_threads);
           }),
           py::arg("model_dir"), py::arg("onnxruntime_library"), py::arg("num_threads"))
      .def_property_readonly("min_points", &nglo::GvoRefiner::min_points)
      .def(
          "refine",
          [](const nglo::GvoRefiner& self, const nglo::KnnIndex& index, const Floats& coarse,
             bool with_confidence) {
            if (rows3(coarse, "coarse") != index.size())
              throw std::invalid_argument("coarse must have one row per indexed point");
            const auto n = static_cast<py::ssize_t>(index.size());
            py::array_t<float> normals({n, py::ssize_t{3}});
            py::array_t<float> confidence(with_confidence ? n : 0);
            const float* cp = coarse.data();
            float* np_ = normals.mutable_data();
            float* fp = with_confidence ? confidence.mutable_data() : nullptr;
            {
              py::gil_scoped_release release;
              self.refine(index, cp, np_, fp);
            }
            py::object conf = with_confidence ? py::object(confidence) : py::object(py::none());
            return py::make_tuple(normals, conf);
          },
          py::arg("index"), py::arg("coarse"), py::arg("confidence"))
      .def(
          "score",
          [](const nglo::GvoRefiner& self, const Floats& features) {
            if (features.ndim() != 3 || features.shape(1) != py::ssize_t(nglo::kCandidateCount) ||
                features.shape(2) != py::ssize_t(nglo::kScaleFeatures))
              throw std::invalid_argument("features must have shape (P, " +
                                          std::to_string(nglo::kCandidateCount) + ", " +
                                          std::to_string(nglo::kScaleFeatures) + ")");
            const auto c = features.shape(0);
            py::array_t<float> angles({c, py::ssize_t(nglo::kCandidateCount)});
            py::array_t<float> weights({c, py::ssize_t(nglo::kCandidateCount)});
            const float* fp = features.data();
            float* ap = angles.mutable_data();
            float* wp = weights.mutable_data();
            {
              py::gil_scoped_release release;
              self.score(fp, static_cast<std::size_t>(c), ap, wp);
            }
            return py::make_tuple(angles, weights);
          },
          py::arg("features"));

  {
    const nglo::NglOptions d;  // the defaults live in C++ only; Python reads them from here
    py::dict defaults;
    defaults["width"] = d.shape.width;
    defaults["depth"] = d.shape.depth;
    defaults["steps"] = d.steps;
    defaults["batch"] = d.batch;
    defaults["k_target"] = d.k_target;
    defaults["k_sigma"] = d.k_sigma;
    defaults["queries_per_point"] = d.queries_per_point;
    defaults["learning_rate"] = d.learning_rate;
    defaults["init_radius"] = d.init_radius;
    defaults["gradient_axis"] = d.gradient_axis;
    defaults["ray_parity"] = d.ray_parity;
    m.attr("NGL_DEFAULTS") = defaults;
  }

  m.def(
      "ngl_normals",
      [](const Points& points, int width, int depth, int steps, int batch, int k_target,
         int k_sigma, double queries_per_point, double learning_rate, double init_radius,
         bool gradient_axis, bool ray_parity, std::uint64_t seed, int num_threads) {
        const std::size_t n = rows_of(points, "points");
        nglo::NglOptions o;
        o.shape = mlp_shape(width, depth);
        o.steps = steps;
        o.batch = batch;
        o.k_target = k_target;
        o.k_sigma = k_sigma;
        o.queries_per_point = queries_per_point;
        o.learning_rate = learning_rate;
        o.init_radius = init_radius;
        o.gradient_axis = gradient_axis;
        o.ray_parity = ray_parity;
        o.seed = seed;
        py::array_t<float> normals({static_cast<py::ssize_t>(n), py::ssize_t{3}});
        float* out = normals.mutable_data();
        const double* p = points.data();
        nglo::NglReport r;
        {
          py::gil_scoped_release release;
          r = nglo::ngl_normals(p, n, o, num_threads, out);
        }
        py::dict report;
        report["first_loss"] = r.first_loss;
        report["last_loss"] = r.last_loss;
        report["flipped"] = r.flipped;
        report["outward_vote"] = r.outward_vote;
        report["parity_flipped"] = r.parity_flipped;
        return py::make_tuple(normals, report);
      },
      py::arg("points"), py::kw_only(), py::arg("width"), py::arg("depth"), py::arg("steps"),
      py::arg("batch"), py::arg("k_target"), py::arg("k_sigma"), py::arg("queries_per_point"),
      py::arg("learning_rate"), py::arg("init_radius"),
      py::arg("gradient_axis"), py::arg("ray_parity"),
      py::arg("seed"), py::arg("num_threads"));

  m.def(
      "turn_inward_patches",
      [](const Points& points, py::array_t<float, py::array::c_style | py::array::forcecast> normals,
         int num_threads) {
        const std::size_t n = rows_of(points, "points");
        if (normals.ndim() != 2 || normals.shape(0) != static_cast<py::ssize_t>(n) ||
            normals.shape(1) != 3)
          throw std::invalid_argument("normals must have the shape of points");
        py::array_t<float> out({static_cast<py::ssize_t>(n), py::ssize_t{3}});
        std::copy(normals.data(), normals.data() + 3 * n, out.mutable_data());
        float* o = out.mutable_data();
        const double* p = points.data();
        std::size_t turned;
        {
          py::gil_scoped_release release;
          turned = nglo::turn_inward_patches(p, n, num_threads, o);
        }
        return py::make_tuple(out, turned);
      },
      py::arg("points"), py::arg("normals"), py::kw_only(), py::arg("num_threads"));

  m.def(
      "mlp_initial_parameters",
      [](int width, int depth, double radius, std::uint64_t seed) {
        const auto v = nglo::mlp_initial_parameters(mlp_shape(width, depth), radius, seed);
        py::array_t<float> out(static_cast<py::ssize_t>(v.size()));
        std::copy(v.begin(), v.end(), out.mutable_data());
        return out;
      },
      py::arg("width"), py::arg("depth"), py::arg("radius"), py::arg("seed"));

  m.def(
      "mlp_eval",
      [](int width, int depth, const Floats& params, const Floats& x) {
        const auto s = mlp_shape(width, depth);
        const float* pp = checked_params(params, s);
        const std::size_t m = rows3(x, "x");
        py::array_t<float> f(static_cast<py::ssize_t>(m));
        py::array_t<float> g({static_cast<py::ssize_t>(m), py::ssize_t{3}});
        nglo::mlp_eval(s, pp, x.data(), m, f.mutable_data(), g.mutable_data());
        return py::make_tuple(f, g);
      },
      py::arg("width"), py::arg("depth"), py::arg("params"), py::arg("x"));

  m.def(
      "mlp_loss_and_gradient",
      [](int width, int depth, const Floats& params, const Floats& q, const Floats& t) {
        const auto s = mlp_shape(width, depth);
        const float* pp = checked_params(params, s);
        const std::size_t m = rows3(q, "queries");
        if (rows3(t, "targets") != m) throw std::invalid_argument("targets must match queries");
        py::array_t<float> g(static_cast<py::ssize_t>(s.parameter_count()));
        const double loss = nglo::mlp_loss_and_gradient(s, pp, q.data(), t.data(), m,
                                                        g.mutable_data());
        return py::make_tuple(loss, g);
      },
      py::arg("width"), py::arg("depth"), py::arg("params"), py::arg("queries"),
      py::arg("targets"));
}
