// The side rules the pipeline applies to its consistently oriented normals (nglo::Orient).
#pragma once

#include <cstddef>
#include <cstdint>

#include "nglo_rt/estimator.hpp"
#include "nglo_rt/knn.hpp"

namespace nglo::detail {

// Turns normals (n x 3 unit) of points (n x 3 float64, the caller's coordinates) to the side
// `options.orient` asks for; records the rule used in info.side, info.vertical_share and
// info.turned. info.closed / info.parity_checked must already hold NGL's ray-check outcome.
// Orient::Outward and closed clouds under Orient::Auto keep NGL's outward side (a scene seen
// from within turns it round: auto_side). Direction and viewpoint: the whole field is first
// turned so that most normals face the target, then each normal facing away from it by more
// than kGrazing (as a cosine) is turned round; normals seen at grazing angles keep the field's
// side, except under viewpoint, where those within kGrazingBand take the side of their clearly
// seen neighbours (settle_grazing). Under these rules and for open clouds under Orient::Auto
// the field is first made consistent across each connected sheet (sheets.hpp; `index` holds
// the points, any scale); then an open terrain-like cloud faces up, and any other open cloud
// the side it bulges to (see face_bulge in orient.cpp).
// When `field` is given (n x 3, NGL's normals, whose sides refined `normals` were given), Auto
// decides an open cloud's rule on it and carries its turns over to `normals` point by point; the
// up and view rules' per-point facing then runs on `normals` (info.turned counts both passes).
void apply_side_rule(const double* points, std::size_t n, const KnnIndex& index, int threads,
                     const EstimateOptions& options, float* normals, EstimateInfo& info,
                     const float* field = nullptr);

// What Auto does with NGL's outward side (auto_side below).
enum class AutoSide { Outward, Inward, Open };

// The side rule of a tiled cloud, on the whole cloud once its tiles' sides agree (each tile's
// sheets already made consistent where the rule asks for it, estimator.cpp): the rules of
// apply_side_rule (the same constants) without the sheet pass, with info.closed and
// info.parity_checked from the whole-cloud sample and, under Auto, `side` from auto_side on the
// sample. The bulge rule treats the cloud as one part (turned as a whole if it bulges the other
// way); the single-view rule follows in estimator.cpp (its layer test on the whole-cloud
// sample). Needs O(1) memory beyond the normals.
void apply_tiled_side_rule(const double* points, std::size_t n, const EstimateOptions& options,
                           float* normals, EstimateInfo& info, AutoSide side);

// The share of normals (n x 3 unit) within 30 degrees of the z axis.
double vertical_share(const float* normals, std::size_t n);

// What Auto does with NGL's outward side, judged on NGL's outward normals `field` (n x 3, the
// index's points in order): keep it (Outward), turn it round (Inward) or take the open rules
// (Open). A cloud too noisy for the ray check keeps it unless it is
// terrain-like (kTerrainShare of the field within 30 deg of the z axis): aerial LiDAR over woods,
// whose leaves make it noisy, would have its ground turned to face down by NGL's outward vote.
// A terrain-like cloud the ray check found closed keeps it unless its points are scattered
// (info.ngl.parity_scattered: parity means little through the volumes of returns that crowns
// leave, and flat closed shapes are clean, at most 0.43 spacings) or kSkyOpen of its clearly
// down-facing normals are open to the sky (open_sky.hpp): the crowns of a wood over its ground
// read as a lid; then info.closed is cleared. Any other cloud the check found closed is
// turned round when kSkyInside of its clearly down-facing normals are open to the sky and
// kEnclosedInside of those lie inside its walls: what the rays found enclosed is open above,
// the free space of a scene seen from within (a street between its facades, a room without its
// ceiling), which its normals face; info.closed is cleared. Otherwise an inside keeps the
// outward side.
AutoSide auto_side(const KnnIndex& index, int threads, const float* field, EstimateInfo& info);

// After the bulge rule (info.side == Bulge): when the cloud is a single view along the mean of its
// n normals (single_view.hpp; `layers` indexes the cloud's points or a uniform sample of them,
// any scale), each normal facing away from that direction by more than kGrazing is turned round
// (the sensor's rays spread around the mean direction, so normals near grazing keep the field's
// side), and info.side becomes View (and `direction`, if not null, receives the view's unit
// direction). Otherwise nothing changes.
void face_single_view(const KnnIndex& layers, int threads, float* normals, std::size_t n,
                      EstimateInfo& info, double* direction = nullptr);

// Viewpoint, after the per-point facing: each normal seen near grazing (|cosine| to its sensor
// below kGrazingBand) takes the side of its kGrazingVoters nearest neighbours that face their
// sensors clearly, each weighted by how clearly (|cosine| - band) and by how closely its normal
// agrees (n_i . n_j, cubed: the sign kept, a neighbour across an edge counts little); it is
// turned when more than kGrazingMajority of that weight is against its side, and the voters'
// normals are not all nearly perpendicular to its own (the weighted mean of |n_i . n_j|^3 at
// least kGrazingAgreement, about 68 degrees: a wall's neighbours on the roof and the ground say
// nothing about which side the wall faces). Near grazing a normal's own few degrees of error
// decide its side; its neighbours seen head-on on the same surface do not share that doubt. `index` holds the points ids[0..index.size()) of the cloud
// (any scale; ids null: all n points in order); the first `decide` of them are decided, the
// others only vote (a tile's margin). Votes read only clear normals, which no call turns, so
// tiles may be settled one after another in any order. Returns the number turned.
std::size_t settle_grazing(const KnnIndex& index, const std::uint32_t* ids, std::size_t decide,
                           int threads, const double* points, const EstimateOptions& options,
                           float* normals);

// A cloud encloses an inside when at least this share of the ray-parity check's rays decide.
// Closed benchmark and training clouds decide 63-100 % of their rays; open sheets, single range
// views and their occlusion holes well under half (views of complex shapes about 10-25 %, where
// rays meet other parts of the view). The check itself already acts from 10 % (ray_parity.cpp):
// on open clouds its turns are then undone or confirmed by the sheet pass.
constexpr double kClosedDecided = 0.5;

// Normals within this cosine of perpendicular to their target keep the field's side.
constexpr double kGrazing = 0.1;
// Viewpoint: normals within this cosine of perpendicular to their sensor take the side of
// their kGrazingVoters nearest neighbours that face theirs clearly (settle_grazing).
constexpr double kGrazingBand = 0.2;
constexpr std::size_t kGrazingVoters = 16;
constexpr double kGrazingMajority = 0.7;
constexpr double kGrazingAgreement = 0.05;
// Auto: an open cloud with at least this share of normals within 30 deg of the z axis is a
// terrain-like sheet and faces up: the consistent field is turned to face up on the whole, then
// each normal still facing down by more than 60 deg (n_z < -kClearlyDown) is turned one by one.
// Ground and roofs all face up; walls and slopes keep the sheet's side (an aerial sensor sees no
// surface facing clearly down, but an oblique view of an object may).
constexpr double kTerrainShare = 0.5;
constexpr double kClearlyDown = 0.5;
// Auto, open, not terrain-like: the largest part is one view when its mean normal is this long.
constexpr double kViewLike = 0.3;
// Auto: a terrain-like cloud the ray check found closed is open when at least this share of its
// clearly down-facing normals lie at the top of their column. Closed benchmark clouds reach at
// most 0.38 (a sparse stripe's bottom points whose columns hold no top point), and none of them
// is terrain-like.
constexpr double kSkyOpen = 0.4;
// Auto: any other cloud the ray check found closed faces its inside when at least this share of
// its clearly down-facing normals are open to the sky. A street between two facades and a room
// without its ceiling: 0.94 and 0.93; the closed benchmark clouds at most 0.38, the scan
// benchmark's merged scans at most 0.08.
constexpr double kSkyInside = 0.7;
// ... and at least this share of those open to the sky lie inside its walls (open_sky.hpp,
// enclosed_share): the floor of the scene (a street, a room), not the ground around a roofless
// building (a numpy sketch of the test: 1.0, 1.0 and 0.03).
constexpr double kEnclosedInside = 0.5;

}  // namespace nglo::detail
