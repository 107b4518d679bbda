// Exact footprint integration of an equirect source (satbake.resample, "Equirect sources: exact
// footprints"): every output texel is the area-weighted mean of the source's pixels over the part
// of the sphere the texel covers, read as a piecewise-constant image.
//
// The chart.  With phi = atan2(x, -z) and z the source frame's y, d(solid angle) = d(phi) dz: the
// chart (u = phi / 2 pi + 1/2, z) is equal-area and every source pixel is a rectangle in it
// (column c: u in [c, c + 1) / W; row y: z between cos(pi (y + 1) / H) and cos(pi y / H)).
//
// Green's theorem.  For a region D left of its boundary, the integral of f over D is the loop
// integral of P dz, P(phi, z) = the integral of f along the row from a fixed phi to phi (the
// row's prefix sum, exact for pixels: linear within a pixel).  The boundary is lifted to a
// continuous phi; a loop that goes once round a pole (winding w = +1: north, -1: south) adds the
// energy of the cap between its start and that pole.  A texel's boundary is its four grid edges,
// each split until straight in the chart (kFlatness), so the sum over all texels of a face grid
// is the source's energy over the grid's footprint exactly (shared edges, one polygon each side),
// and a constant source gives exactly that constant (value = energy / area of the same polygon).
// Vertices within 1e-10 rad of a pole are put on it: the boundary meets the pole along its two
// meridians, the turn between them taken the way that keeps the texel on the left.
#pragma once

#include "common.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

namespace satbake::footprint {

constexpr double kPi = 3.141592653589793;
constexpr double kTwoPi = 2.0 * kPi;
constexpr double kPoleSnap2 = 1e-20;  // x^2 + z^2 below which a vertex is on a pole (1e-10 rad)
// An edge piece is split while the chart's straight chord leaves the true edge by more than this
// fraction of the piece's length (at its midpoint).  The sliver between them is shared by the two
// texels of the edge, so it moves area between neighbours and never loses any; at this value a
// texel's polygon differs from its footprint by under 1e-4 of its area (tests/test_footprint.py).
constexpr double kFlatness = 1e-3;
constexpr int kMaxDepth = 24;  // splits of one edge piece at most (2^-24 of a texel side)

struct Vec3 {
  double x, y, z;
};

// A boundary vertex in the chart: u in turns [0, 1], z in [-1, 1]; u is NaN on a pole (z = +-1).
struct ChartPoint {
  double u, z;
  bool pole() const { return std::isnan(u); }
};

inline Vec3 rotate(const double* rot, const Vec3& d) {
  return {rot[0] * d.x + rot[1] * d.y + rot[2] * d.z, rot[3] * d.x + rot[4] * d.y + rot[5] * d.z,
          rot[6] * d.x + rot[7] * d.y + rot[8] * d.z};
}

// Source-frame unit direction to chart point.
inline ChartPoint chart(const Vec3& d) {
  if (d.x * d.x + d.z * d.z < kPoleSnap2) {
    return {std::numeric_limits<double>::quiet_NaN(), d.y > 0.0 ? 1.0 : -1.0};
  }
  return {std::atan2(d.x, -d.z) / kTwoPi + 0.5, std::min(1.0, std::max(-1.0, d.y))};
}

// b - a in turns, wrapped to [-1/2, 1/2).
inline double wrap_turn(double du) { return du - std::floor(du + 0.5); }

// The point of the chart's straight chord from a to b halfway, as a unit vector.
inline Vec3 chord_midpoint(const ChartPoint& a, const ChartPoint& b) {
  double u;
  if (a.pole()) {
    u = b.u;
  } else if (b.pole()) {
    u = a.u;
  } else {
    u = a.u + 0.5 * wrap_turn(b.u - a.u);
  }
  const double z = 0.5 * (a.z + b.z);
  const double rho = std::sqrt(std::max(0.0, 1.0 - z * z));
  const double phi = kTwoPi * (u - 0.5);
  return {rho * std::sin(phi), z, -rho * std::cos(phi)};
}

// Whether the chart chord a-b stays within kFlatness |b - a| of the true edge point m (all unit
// vectors in the source frame), measured across the chord.
inline bool flat(const Vec3& a, const Vec3& b, const Vec3& m, const ChartPoint& ca,
                 const ChartPoint& cb, double flatness) {
  if (ca.pole() && cb.pole()) return false;
  const Vec3 c = chord_midpoint(ca, cb);
  const double tx = b.x - a.x, ty = b.y - a.y, tz = b.z - a.z;
  const double length2 = tx * tx + ty * ty + tz * tz;
  if (length2 == 0.0) return true;
  const double ex = c.x - m.x, ey = c.y - m.y, ez = c.z - m.z;
  const double along = (ex * tx + ey * ty + ez * tz) / length2;
  const double px = ex - along * tx, py = ey - along * ty, pz = ez - along * tz;
  return px * px + py * py + pz * pz <= flatness * flatness * length2;
}

// A grid of footprints: Grid::direction(face, gx, gy) is the unit world direction of grid point
// (gx, gy) in [0, M]^2 of a face (texel (i, j) spans [i, i + 1] x [j, j + 1]).
//
// Split edge ga-gb (grid points) recursively, appending its interior chart points in order.
template <class Grid>
void split_edge(const Grid& grid, const double* rot, int face, double ax, double ay, double bx,
                double by, const Vec3& a, const Vec3& b, const ChartPoint& ca,
                const ChartPoint& cb, double flatness, int depth, std::vector<ChartPoint>& out) {
  if (depth >= kMaxDepth) return;
  const double mx = 0.5 * (ax + bx), my = 0.5 * (ay + by);
  const Vec3 m = rotate(rot, grid.direction(face, mx, my));
  if (flat(a, b, m, ca, cb, flatness)) return;
  const ChartPoint cm = chart(m);
  split_edge(grid, rot, face, ax, ay, mx, my, a, m, ca, cm, flatness, depth + 1, out);
  out.push_back(cm);
  split_edge(grid, rot, face, mx, my, bx, by, m, b, cm, cb, flatness, depth + 1, out);
}

// The boundary geometry of texel rows [row0, row1) of one face of a grid of M x M texels,
// independent of the source (a resampling plan holds one per block of rows): grid points'
// chart positions for grid rows row0 .. row1, and per grid row gy one band of the points of its M
// horizontal edges (gx, gy)-(gx + 1, gy) and, for gy < row1, of its M + 1 vertical edges
// (gx, gy)-(gx, gy + 1).
struct Geometry {
  int face = 0;
  i64 m = 0, row0 = 0, row1 = 0;
  bool reversed = false;  // the loop (i, j), (i + 1, j), (i + 1, j + 1) turns clockwise
  std::vector<ChartPoint> corners;                       // [row1 - row0 + 1, M + 1]
  std::vector<std::vector<ChartPoint>> band_points;      // per grid row
  std::vector<std::vector<std::uint32_t>> band_offsets;  // 2 M + 2 per grid row

  size_t nbytes() const {
    size_t total = corners.size() * sizeof(ChartPoint);
    for (const auto& p : band_points) total += p.size() * sizeof(ChartPoint);
    for (const auto& o : band_offsets) total += o.size() * sizeof(std::uint32_t);
    return total;
  }
  const ChartPoint& corner(i64 gx, i64 gy) const {
    return corners[static_cast<size_t>((gy - row0) * (m + 1) + gx)];
  }
  // Interior points [first, last) of horizontal edge (gx, gy)-(gx + 1, gy).
  std::pair<const ChartPoint*, const ChartPoint*> horizontal(i64 gx, i64 gy) const {
    const size_t band = static_cast<size_t>(gy - row0);
    const ChartPoint* base = band_points[band].data();
    return {base + band_offsets[band][gx], base + band_offsets[band][gx + 1]};
  }
  // Interior points of vertical edge (gx, gy)-(gx, gy + 1), gy < row1.
  std::pair<const ChartPoint*, const ChartPoint*> vertical(i64 gx, i64 gy) const {
    const size_t band = static_cast<size_t>(gy - row0);
    const ChartPoint* base = band_points[band].data();
    return {base + band_offsets[band][m + gx], base + band_offsets[band][m + gx + 1]};
  }
};

// The geometry of texel rows [row0, row1) of face `face` (one thread: callers run faces and row
// blocks in parallel).  orientation: +1 where the texel loop (i, j), (i + 1, j), (i + 1, j + 1),
// (i, j + 1) runs counter-clockwise in the chart, the texel on its left.
template <class Grid>
Geometry build_geometry(const Grid& grid, const double* rot, int face, i64 m, i64 row0, i64 row1,
                        int orientation, double flatness = kFlatness) {
  Geometry g;
  g.face = face;
  g.m = m;
  g.row0 = row0;
  g.row1 = row1;
  g.reversed = orientation < 0;
  const i64 side = m + 1, rows = row1 - row0 + 1;
  g.corners.resize(static_cast<size_t>(rows * side));
  std::vector<Vec3> directions(g.corners.size());
  for (i64 k = 0; k < rows * side; ++k) {
    const i64 gy = row0 + k / side, gx = k % side;
    directions[k] = rotate(rot, grid.direction(face, static_cast<double>(gx),
                                               static_cast<double>(gy)));
    g.corners[k] = chart(directions[k]);
  }
  g.band_points.resize(static_cast<size_t>(rows));
  g.band_offsets.resize(static_cast<size_t>(rows));
  for (i64 gy = row0; gy <= row1; ++gy) {
    auto& points = g.band_points[static_cast<size_t>(gy - row0)];
    auto& offsets = g.band_offsets[static_cast<size_t>(gy - row0)];
    offsets.assign(static_cast<size_t>(2 * m + 2), 0);
    const auto at = [&](i64 gx, i64 y) { return static_cast<size_t>((y - row0) * side + gx); };
    const auto split = [&](i64 ax, i64 ay, i64 bx, i64 by) {
      const size_t a = at(ax, ay), b = at(bx, by);
      split_edge(grid, rot, face, static_cast<double>(ax), static_cast<double>(ay),
                 static_cast<double>(bx), static_cast<double>(by), directions[a], directions[b],
                 g.corners[a], g.corners[b], flatness, 0, points);
    };
    for (i64 gx = 0; gx < m; ++gx) {
      offsets[static_cast<size_t>(gx)] = static_cast<std::uint32_t>(points.size());
      split(gx, gy, gx + 1, gy);
    }
    for (i64 gx = 0; gx <= m; ++gx) {
      offsets[static_cast<size_t>(m + gx)] = static_cast<std::uint32_t>(points.size());
      if (gy < row1) split(gx, gy, gx, gy + 1);
    }
    offsets[static_cast<size_t>(2 * m + 1)] = static_cast<std::uint32_t>(points.size());
  }
  return g;
}

// The equirect source as the integrator reads it: pixels [H, W, 3] float32 and, in float64, the
// rows' z bounds, each row's ring energy R_y = (2 pi / W) sum_x L and the energy of the caps from
// each pole down (up) to each row bound.
struct Equirect {
  const float* pixels;
  i64 height, width;
  std::vector<double> z_bound;     // [H + 1]: cos(pi y / H), 1 down to -1
  std::vector<double> ring;        // [H, 3]
  std::vector<double> cap_north;   // [H + 1, 3]: energy of rows above bound y
  std::vector<double> cap_south;   // [H + 1, 3]: energy of rows below bound y

  Equirect(const float* p, i64 h, i64 w) : pixels(p), height(h), width(w) {
    z_bound.resize(static_cast<size_t>(h + 1));
    for (i64 y = 0; y <= h; ++y) z_bound[y] = std::cos(kPi * static_cast<double>(y) / h);
    z_bound[0] = 1.0;
    z_bound[h] = -1.0;
    ring.assign(static_cast<size_t>(3 * h), 0.0);
    parallel_for(h, [&](i64 y) {
      double sum[3] = {0.0, 0.0, 0.0};
      const float* row = pixels + y * width * 3;
      for (i64 x = 0; x < width; ++x) {
        for (int c = 0; c < 3; ++c) sum[c] += static_cast<double>(row[3 * x + c]);
      }
      for (int c = 0; c < 3; ++c) ring[3 * y + c] = sum[c] * (kTwoPi / width);
    });
    cap_north.assign(static_cast<size_t>(3 * (h + 1)), 0.0);
    cap_south.assign(static_cast<size_t>(3 * (h + 1)), 0.0);
    for (i64 y = 0; y < h; ++y) {
      const double dz = z_bound[y] - z_bound[y + 1];
      for (int c = 0; c < 3; ++c) cap_north[3 * (y + 1) + c] = cap_north[3 * y + c] + ring[3 * y + c] * dz;
    }
    for (i64 y = h - 1; y >= 0; --y) {
      const double dz = z_bound[y] - z_bound[y + 1];
      for (int c = 0; c < 3; ++c) cap_south[3 * y + c] = cap_south[3 * (y + 1) + c] + ring[3 * y + c] * dz;
    }
  }

  const float* pixel(i64 y, i64 column) const {
    i64 x = column % width;
    if (x < 0) x += width;
    return pixels + (y * width + x) * 3;
  }

  // The row a segment leaving z towards increasing (up > 0) or decreasing z runs in.
  i64 row_leaving(double z, bool up) const {
    i64 y = static_cast<i64>(std::floor(std::acos(std::min(1.0, std::max(-1.0, z))) * height / kPi));
    y = std::min(std::max(y, i64{0}), height - 1);
    if (up) {  // z_bound[y] > z >= z_bound[y + 1]
      while (y > 0 && z >= z_bound[y]) --y;
      while (y < height - 1 && z < z_bound[y + 1]) ++y;
    } else {  // z_bound[y] >= z > z_bound[y + 1]
      while (y > 0 && z > z_bound[y]) --y;
      while (y < height - 1 && z <= z_bound[y + 1]) ++y;
    }
    return y;
  }

  // Energy of the cap from z up to the north pole (north) or down to the south pole.
  void cap(double z, bool north, double out[3]) const {
    if (north) {
      const i64 y = row_leaving(z, true);
      for (int c = 0; c < 3; ++c) out[c] = cap_north[3 * y + c] + ring[3 * y + c] * (z_bound[y] - z);
    } else {
      const i64 y = row_leaving(z, false);
      for (int c = 0; c < 3; ++c) {
        out[c] = cap_south[3 * (y + 1) + c] + ring[3 * y + c] * (z - z_bound[y + 1]);
      }
    }
  }
};

// Accumulates the loop integral of P dz, P relative to a home column h (the loop integral of any
// function of z alone vanishes, so the result does not depend on h; near h the sums are short and
// exact to rounding): acc[0..2] colour, acc[3] area.
struct LoopIntegral {
  const Equirect& src;
  i64 home;
  double acc[4] = {0.0, 0.0, 0.0, 0.0};

  // Sum of row y's pixels over columns [home, column) (negative below home), channel c, in units
  // of pixels.
  void prefix(i64 y, i64 column, double out[3]) const {
    out[0] = out[1] = out[2] = 0.0;
    if (column >= home) {
      for (i64 x = home; x < column; ++x) {
        const float* p = src.pixel(y, x);
        for (int c = 0; c < 3; ++c) out[c] += static_cast<double>(p[c]);
      }
    } else {
      for (i64 x = column; x < home; ++x) {
        const float* p = src.pixel(y, x);
        for (int c = 0; c < 3; ++c) out[c] -= static_cast<double>(p[c]);
      }
    }
  }

  // The segment (xa, za) -> (xb, zb), x in lifted columns: exact over the pixels it crosses (P is
  // linear in x within a pixel, so each piece's midpoint value is its mean).
  void segment(double xa, double za, double xb, double zb) {
    const double dz = zb - za;
    if (dz == 0.0) return;
    const double dx = xb - xa;
    const double scale = kTwoPi / src.width;
    const bool up = dz > 0.0;
    i64 y = src.row_leaving(za, up);
    i64 column = static_cast<i64>(std::floor(xa));
    if (dx < 0.0 && static_cast<double>(column) == xa) --column;
    double g[3];
    prefix(y, column, g);
    double lambda = 0.0, z_prev = za;
    // Each step crosses a row or a column bound (or ends), so the walk ends.
    const i64 steps = src.height + static_cast<i64>(std::fabs(dx)) + 4;
    for (i64 step = 0; step <= steps; ++step) {
      double lambda_row = std::numeric_limits<double>::infinity();
      double z_row = 0.0;
      if (up && y > 0) {
        z_row = src.z_bound[y];
        lambda_row = (z_row - za) / dz;
      } else if (!up && y < src.height - 1) {
        z_row = src.z_bound[y + 1];
        lambda_row = (z_row - za) / dz;
      }
      double lambda_col = std::numeric_limits<double>::infinity();
      if (dx > 0.0) lambda_col = (static_cast<double>(column + 1) - xa) / dx;
      if (dx < 0.0) lambda_col = (static_cast<double>(column) - xa) / dx;
      const double first = std::min(lambda_row, lambda_col);
      const bool last = first >= 1.0 || step == steps;
      const double next = last ? 1.0 : std::max(first, lambda);
      const bool cross_row = !last && lambda_row <= lambda_col;
      const bool cross_col = !last && lambda_col <= lambda_row;
      const double z_next = last ? zb : (cross_row ? z_row : za + next * dz);
      const double x_mid = xa + 0.5 * (lambda + next) * dx;
      const double frac = x_mid - static_cast<double>(column);
      const float* p = src.pixel(y, column);
      const double w = (z_next - z_prev) * scale;
      for (int c = 0; c < 3; ++c) acc[c] += w * (g[c] + frac * static_cast<double>(p[c]));
      acc[3] += w * (x_mid - static_cast<double>(home));
      if (last) return;
      if (cross_col && dx > 0.0) {
        for (int c = 0; c < 3; ++c) g[c] += static_cast<double>(p[c]);
        ++column;
      } else if (cross_col) {
        --column;
        const float* q = src.pixel(y, column);
        for (int c = 0; c < 3; ++c) g[c] -= static_cast<double>(q[c]);
      }
      if (cross_row) {
        y += up ? -1 : 1;
        prefix(y, column, g);
      }
      lambda = next;
      z_prev = z_next;
    }
  }
};

// Integrates the source over the region left of the closed loop pts[0..n): value[c] = energy /
// area, the area-weighted mean radiance.  Returns the area (sr).
inline double integrate_loop(const Equirect& src, const ChartPoint* pts, i64 n, double value[3]) {
  i64 start = 0;
  while (start < n && pts[start].pole()) ++start;
  value[0] = value[1] = value[2] = std::numeric_limits<double>::quiet_NaN();
  if (start == n) return 0.0;
  const double width = static_cast<double>(src.width);
  const double x0 = pts[start].u * width;
  const double z0 = pts[start].z;
  LoopIntegral loop{src, static_cast<i64>(std::floor(x0))};
  double x = x0, z = z0;
  double u_prev = pts[start].u;
  for (i64 k = 1; k <= n; ++k) {
    const ChartPoint& p = pts[(start + k) % n];
    if (!p.pole()) {
      const double xn = x + wrap_turn(p.u - u_prev) * width;
      loop.segment(x, z, xn, p.z);
      x = xn;
      z = p.z;
      u_prev = p.u;
      continue;
    }
    // Along the meridian into the pole, the turn about it, out along the next point's meridian.
    i64 next = k + 1;
    while (next <= n + 1 && pts[(start + next) % n].pole()) ++next;
    const ChartPoint& q = pts[(start + next) % n];
    loop.segment(x, z, x, p.z);
    const double turn = q.u - u_prev - std::floor(q.u - u_prev);  // [0, 1)
    // Texel on the left: about the north pole the loop turns towards -phi, about the south
    // towards +phi (no turn where both meridians are one: a boundary that only touches the pole).
    const double du = turn == 0.0 ? 0.0 : (p.z > 0.0 ? turn - 1.0 : turn);
    x += du * width;
    z = p.z;
    u_prev = q.u;
    k = next - 1;  // the next iteration goes from the pole to q, along q's meridian
  }
  // The walk ends at the start point (z = z0), x0 + w W for a loop that goes w times round.
  const long winding = std::lround((x - x0) / width);
  double energy[3] = {loop.acc[0], loop.acc[1], loop.acc[2]};
  double area = loop.acc[3];
  if (winding != 0) {
    double cap[3];
    src.cap(z0, winding > 0, cap);
    for (int c = 0; c < 3; ++c) energy[c] += cap[c];
    area += kTwoPi * (winding > 0 ? 1.0 - z0 : 1.0 + z0);
  }
  if (area < 0.0) {  // a texel holding both poles (a face of 1 or 2 texels): the loop gave the
    for (int c = 0; c < 3; ++c) energy[c] += src.cap_north[3 * src.height + c];  // rest, less 4 pi
    area += 2.0 * kTwoPi;
  }
  for (int c = 0; c < 3; ++c) value[c] = energy[c] / area;
  return area;
}

// The closed boundary of texel (i, j): its corners and edge interior points in the order
// (i, j) -> (i + 1, j) -> (i + 1, j + 1) -> (i, j + 1), reversed where the face's orientation
// needs it (texel on the left in the chart).
inline void texel_loop(const Geometry& g, i64 i, i64 j, std::vector<ChartPoint>& loop) {
  loop.clear();
  loop.push_back(g.corner(i, j));
  auto bottom = g.horizontal(i, j);
  loop.insert(loop.end(), bottom.first, bottom.second);
  loop.push_back(g.corner(i + 1, j));
  auto right = g.vertical(i + 1, j);
  loop.insert(loop.end(), right.first, right.second);
  loop.push_back(g.corner(i + 1, j + 1));
  auto top = g.horizontal(i, j + 1);
  loop.insert(loop.end(), std::reverse_iterator(top.second), std::reverse_iterator(top.first));
  loop.push_back(g.corner(i, j + 1));
  auto left = g.vertical(i, j);
  loop.insert(loop.end(), std::reverse_iterator(left.second), std::reverse_iterator(left.first));
  if (g.reversed) std::reverse(loop.begin(), loop.end());
}

// Texel rows [j0, j1) (within g's) of face g.face into out [F, M, M, 3] float32 (and, when not
// null, area [F, M, M] float64, each polygon's solid angle): every texel's mean over its
// footprint.
inline void integrate_rows(const Geometry& g, const Equirect& src, i64 j0, i64 j1, float* out,
                           double* area) {
  const i64 m = g.m;
  std::vector<ChartPoint> loop;
  loop.reserve(64);
  for (i64 j = j0; j < j1; ++j) {
    for (i64 i = 0; i < m; ++i) {
      texel_loop(g, i, j, loop);
      double value[3];
      const double a = integrate_loop(src, loop.data(), static_cast<i64>(loop.size()), value);
      const i64 texel = (g.face * m + j) * m + i;
      for (int c = 0; c < 3; ++c) out[3 * texel + c] = static_cast<float>(value[c]);
      if (area != nullptr) area[texel] = a;
    }
  }
}

// Rows per block when the geometry is built on the fly (one block's geometry per thread).
constexpr i64 kBlockRows = 8;

}  // namespace satbake::footprint
