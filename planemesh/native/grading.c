/* Graded Steiner points between a patch's boundary and its grid (planemesh.grading.graded_points), with the
 * loop segments in a uniform grid of cells instead of a tree of shapely geometries.
 *
 * The same quadtree as the numpy path, level by level: a cell is quartered while it is larger than the size
 * field min_j (len_j + rate * dist(centre, segment j)) over the segments within size / rate (and larger than
 * half the shortest segment, and its quarters no smaller than min_cell); a cell that stays whole is a point
 * when its centre lies at least margin * size from every segment and inside the polygon.  Distances are
 * GEOS's point-to-segment formula, operation for operation (the same bits as shapely.distance); inside is
 * the even-odd rule of a ray along +x, which agrees with shapely wherever a point is that far from the loops.
 *
 * Plain C99, no Python headers: compiled into planemesh.native._kernels at install time (kernels.h).
 */
#include <math.h>
#include <stdint.h>

#include "kernels.h"
#include <stdlib.h>
#include <string.h>

typedef int64_t i64;

typedef struct {
    const double *xy;
    const i64 *seg;
    i64 n_seg;
    double x0, y0, h;
    i64 nx, ny;
    i64 *start, *items; /* segments of each cell (CSR) */
    i64 *stamp, tick;   /* a segment seen in this query */
} Grid;

/* GEOS's Distance::pointToSegment, operation for operation */
static double point_segment(double px, double py, double ax, double ay, double bx, double by) {
    double dx, dy;
    if (ax == bx && ay == by) {
        dx = px - ax;
        dy = py - ay;
        return sqrt(dx * dx + dy * dy);
    }
    double len2 = (bx - ax) * (bx - ax) + (by - ay) * (by - ay);
    double r = ((px - ax) * (bx - ax) + (py - ay) * (by - ay)) / len2;
    if (r <= 0.0) {
        dx = px - ax;
        dy = py - ay;
        return sqrt(dx * dx + dy * dy);
    }
    if (r >= 1.0) {
        dx = px - bx;
        dy = py - by;
        return sqrt(dx * dx + dy * dy);
    }
    double s = ((ay - py) * (bx - ax) - (ax - px) * (by - ay)) / len2;
    return fabs(s) * sqrt(len2);
}

static i64 clampi(double t, i64 hi) {
    if (!(t > 0.0)) return 0;
    if (t >= (double)hi) return hi - 1;
    return (i64)t;
}

static int grid_build(Grid *g, const double *xy, const i64 *seg, i64 n_seg, double cell) {
    g->xy = xy;
    g->seg = seg;
    g->n_seg = n_seg;
    double x0 = INFINITY, y0 = INFINITY, x1 = -INFINITY, y1 = -INFINITY;
    for (i64 s = 0; s < n_seg; s++)
        for (int e = 0; e < 2; e++) {
            const double *p = xy + 2 * seg[2 * s + e];
            if (p[0] < x0) x0 = p[0];
            if (p[0] > x1) x1 = p[0];
            if (p[1] < y0) y0 = p[1];
            if (p[1] > y1) y1 = p[1];
        }
    if (n_seg == 0) x0 = y0 = x1 = y1 = 0.0; /* no loops: one empty cell */
    double w = x1 - x0 > y1 - y0 ? x1 - x0 : y1 - y0;
    double h = cell > w / 256.0 ? cell : w / 256.0; /* at most 257 x 257 cells */
    if (!(h > 0.0)) h = 1.0;
    g->x0 = x0;
    g->y0 = y0;
    g->h = h;
    g->nx = (i64)((x1 - x0) / h) + 1;
    g->ny = (i64)((y1 - y0) / h) + 1;
    i64 cells = g->nx * g->ny;
    g->start = calloc((size_t)cells + 1, sizeof(i64));
    g->stamp = calloc((size_t)(n_seg > 0 ? n_seg : 1), sizeof(i64));
    i64 *fill = calloc((size_t)cells, sizeof(i64));
    if (!g->start || !g->stamp || !fill) {
        free(fill);
        return -1;
    }
    for (int pass = 0; pass < 2; pass++) {
        for (i64 s = 0; s < n_seg; s++) {
            const double *a = xy + 2 * seg[2 * s], *b = xy + 2 * seg[2 * s + 1];
            i64 i0 = clampi(((a[0] < b[0] ? a[0] : b[0]) - x0) / h, g->nx);
            i64 i1 = clampi(((a[0] < b[0] ? b[0] : a[0]) - x0) / h, g->nx);
            i64 j0 = clampi(((a[1] < b[1] ? a[1] : b[1]) - y0) / h, g->ny);
            i64 j1 = clampi(((a[1] < b[1] ? b[1] : a[1]) - y0) / h, g->ny);
            for (i64 j = j0; j <= j1; j++)
                for (i64 i = i0; i <= i1; i++) {
                    i64 c = j * g->nx + i;
                    if (pass == 0)
                        g->start[c + 1]++;
                    else
                        g->items[g->start[c] + fill[c]++] = s;
                }
        }
        if (pass == 0) {
            for (i64 c = 0; c < cells; c++) g->start[c + 1] += g->start[c];
            g->items = malloc((size_t)(g->start[cells] > 0 ? g->start[cells] : 1) * sizeof(i64));
            if (!g->items) {
                free(fill);
                return -1;
            }
        }
    }
    free(fill);
    return 0;
}

static void grid_free(Grid *g) {
    free(g->start);
    free(g->items);
    free(g->stamp);
}

/* the segments of the cells overlapping the box of half-width r around (px, py), each once: visit(s) */
#define FOR_NEAR(g, px, py, r, s, body)                                          \
    do {                                                                         \
        (g)->tick++;                                                             \
        double lo_x_ = ((px) - (r) - (g)->x0) / (g)->h, hi_x_ = ((px) + (r) - (g)->x0) / (g)->h; \
        double lo_y_ = ((py) - (r) - (g)->y0) / (g)->h, hi_y_ = ((py) + (r) - (g)->y0) / (g)->h; \
        if (hi_x_ < 0.0 || hi_y_ < 0.0 || lo_x_ >= (double)(g)->nx || lo_y_ >= (double)(g)->ny) break; \
        i64 i0_ = clampi(lo_x_, (g)->nx), i1_ = clampi(hi_x_, (g)->nx);          \
        i64 j0_ = clampi(lo_y_, (g)->ny), j1_ = clampi(hi_y_, (g)->ny);          \
        for (i64 j_ = j0_; j_ <= j1_; j_++)                                      \
            for (i64 i_ = i0_; i_ <= i1_; i_++) {                                \
                i64 c_ = j_ * (g)->nx + i_;                                      \
                for (i64 q_ = (g)->start[c_]; q_ < (g)->start[c_ + 1]; q_++) {   \
                    i64 s = (g)->items[q_];                                      \
                    if ((g)->stamp[s] == (g)->tick) continue;                    \
                    (g)->stamp[s] = (g)->tick;                                   \
                    body                                                         \
                }                                                                \
            }                                                                    \
    } while (0)

static double seg_dist(const Grid *g, i64 s, double px, double py) {
    const double *a = g->xy + 2 * g->seg[2 * s], *b = g->xy + 2 * g->seg[2 * s + 1];
    return point_segment(px, py, a[0], a[1], b[0], b[1]);
}

/* inside the loops: the even-odd count of segments crossing the ray from (px, py) along +x */
static int inside(Grid *g, double px, double py) {
    double fy = (py - g->y0) / g->h;
    if (fy < 0.0 || fy >= (double)g->ny) return 0;
    i64 j = (i64)fy, i0 = clampi((px - g->x0) / g->h, g->nx);
    if (px - g->x0 >= g->h * (double)g->nx) return 0;
    int odd = 0;
    g->tick++;
    for (i64 i = i0; i < g->nx; i++) {
        i64 c = j * g->nx + i;
        for (i64 q = g->start[c]; q < g->start[c + 1]; q++) {
            i64 s = g->items[q];
            if (g->stamp[s] == g->tick) continue;
            g->stamp[s] = g->tick;
            const double *a = g->xy + 2 * g->seg[2 * s], *b = g->xy + 2 * g->seg[2 * s + 1];
            if ((a[1] > py) != (b[1] > py) && px < (b[0] - a[0]) * (py - a[1]) / (b[1] - a[1]) + a[0]) odd ^= 1;
        }
    }
    return odd;
}

/* The graded points of the n0 level-0 cell centres (n0 * 2) with cell edge vectors da, db and size size0, for
 * the loop segments seg (n_seg * 2, into xy) of lengths seglen: written to out (room cap * 2) level by level,
 * in cell order.  Returns how many there are (more than cap: call again with room for them), -2 when out of
 * memory. */
i64 graded_points(const double *xy, i64 n_seg, const i64 *seg, const double *seglen, i64 n0, const double *centres0,
                  const double *da, const double *db, double size0, double margin, double rate, double min_cell,
                  double smallest, double tie, i64 max_levels, double *out, i64 cap) {
    Grid g;
    memset(&g, 0, sizeof g);
    i64 total = -2, m = n0;
    double *cur = malloc((size_t)(m > 0 ? m : 1) * 2 * sizeof(double)), *next = NULL;
    uint8_t *split = NULL;
    if (!cur || grid_build(&g, xy, seg, n_seg, size0) != 0) goto done;
    memcpy(cur, centres0, (size_t)m * 2 * sizeof(double));
    total = 0;
    double f = 1.0;
    for (i64 level = 0; level <= max_levels && m > 0; level++) {
        double s = f * size0, reach = s / rate, near = margin * s * (1 - tie);
        uint8_t *sp = realloc(split, (size_t)m);
        if (!sp) {
            total = -2;
            goto done;
        }
        split = sp;
        i64 n_split = 0;
        for (i64 k = 0; k < m; k++) {
            double px = cur[2 * k], py = cur[2 * k + 1], size = INFINITY;
            int close = 0;
            FOR_NEAR(&g, px, py, reach > near ? reach : near, j, {
                double d = seg_dist(&g, j, px, py);
                if (d < near) close = 1;
                if (d <= reach) {
                    double want = seglen[j] + rate * d;
                    if (want < size) size = want;
                }
            });
            split[k] = s > size * (1 + tie) && s > 0.5 * smallest && 0.5 * s >= min_cell * (1 - tie) && level < max_levels;
            n_split += split[k];
            if (!split[k] && !close && inside(&g, px, py)) {
                if (total < cap) {
                    out[2 * total] = px;
                    out[2 * total + 1] = py;
                }
                total++;
            }
        }
        if (!n_split) break;
        double *nx = realloc(next, (size_t)n_split * 8 * sizeof(double));
        if (!nx) {
            total = -2;
            goto done;
        }
        next = nx;
        double q = 0.25 * f;
        double qa[2] = {q * da[0], q * da[1]}, qb[2] = {q * db[0], q * db[1]};
        /* the quarters, as the numpy path concatenates them: all (-a, -b), then (+a, -b), (-a, +b), (+a, +b) */
        const double sa[4] = {-1, 1, -1, 1}, sb[4] = {-1, -1, 1, 1};
        i64 w = 0;
        for (int part = 0; part < 4; part++)
            for (i64 k = 0; k < m; k++) {
                if (!split[k]) continue;
                double x = cur[2 * k], y = cur[2 * k + 1];
                x = sa[part] < 0 ? x - qa[0] : x + qa[0];
                y = sa[part] < 0 ? y - qa[1] : y + qa[1];
                x = sb[part] < 0 ? x - qb[0] : x + qb[0];
                y = sb[part] < 0 ? y - qb[1] : y + qb[1];
                next[2 * w] = x;
                next[2 * w + 1] = y;
                w++;
            }
        double *t = cur;
        cur = next;
        next = t;
        m = w;
        f *= 0.5;
    }
done:
    grid_free(&g);
    free(cur);
    free(next);
    free(split);
    return total;
}

/* The grid points (n_grid * 2) that lie inside the loops (seg into xy, as graded_points) and at least radius
 * from every one of the samples (n_samples * 2, the loops densified): keep (n_grid) 1 or 0.  The distance is
 * the kd-tree's, sqrt(dx * dx + dy * dy); inside, the even-odd rule (a point that far from the loops is where
 * shapely puts it).  Returns 0, -2 when out of memory. */
i64 grid_keep(const double *xy, i64 n_seg, const i64 *seg, i64 n_grid, const double *grid, i64 n_samples,
              const double *samples, double radius, uint8_t *keep) {
    Grid g;
    memset(&g, 0, sizeof g);
    i64 status = -2, *start = NULL, *items = NULL, *fill = NULL;
    if (grid_build(&g, xy, seg, n_seg, radius) != 0) goto done;
    /* the samples bucketed in cells of the radius: a sample nearer than it lies in the 3 x 3 cells around */
    double x0 = INFINITY, y0 = INFINITY, x1 = -INFINITY, y1 = -INFINITY;
    for (i64 i = 0; i < n_samples; i++) {
        const double *p = samples + 2 * i;
        if (p[0] < x0) x0 = p[0];
        if (p[0] > x1) x1 = p[0];
        if (p[1] < y0) y0 = p[1];
        if (p[1] > y1) y1 = p[1];
    }
    if (n_samples == 0) x0 = y0 = x1 = y1 = 0.0;
    double w = x1 - x0 > y1 - y0 ? x1 - x0 : y1 - y0;
    double h = radius > w / 1024.0 ? radius : w / 1024.0;
    if (!(h > 0.0)) h = 1.0;
    i64 nx = n_samples ? (i64)((x1 - x0) / h) + 1 : 1, ny = n_samples ? (i64)((y1 - y0) / h) + 1 : 1;
    start = calloc((size_t)(nx * ny + 1), sizeof(i64));
    items = malloc((size_t)(n_samples > 0 ? n_samples : 1) * sizeof(i64));
    fill = calloc((size_t)(nx * ny), sizeof(i64));
    if (!start || !items || !fill) goto done;
    for (i64 i = 0; i < n_samples; i++) {
        const double *p = samples + 2 * i;
        start[clampi((p[1] - y0) / h, ny) * nx + clampi((p[0] - x0) / h, nx) + 1]++;
    }
    for (i64 c = 0; c < nx * ny; c++) start[c + 1] += start[c];
    for (i64 i = 0; i < n_samples; i++) {
        const double *p = samples + 2 * i;
        i64 c = clampi((p[1] - y0) / h, ny) * nx + clampi((p[0] - x0) / h, nx);
        items[start[c] + fill[c]++] = i;
    }
    for (i64 k = 0; k < n_grid; k++) {
        double px = grid[2 * k], py = grid[2 * k + 1];
        int ok = inside(&g, px, py);
        if (ok && n_samples) {
            double fx = (px - x0) / h, fy = (py - y0) / h;
            i64 i0 = clampi(fx - 1.0, nx), i1 = clampi(fx + 1.0, nx), j0 = clampi(fy - 1.0, ny), j1 = clampi(fy + 1.0, ny);
            if (fx + 1.0 < 0.0 || fy + 1.0 < 0.0 || fx - 1.0 >= (double)nx || fy - 1.0 >= (double)ny) i1 = i0 - 1;
            for (i64 j = j0; ok && j <= j1; j++)
                for (i64 i = i0; ok && i <= i1; i++) {
                    i64 c = j * nx + i;
                    for (i64 q = start[c]; q < start[c + 1]; q++) {
                        const double *s = samples + 2 * items[q];
                        double dx = px - s[0], dy = py - s[1];
                        if (sqrt(dx * dx + dy * dy) < radius) {
                            ok = 0;
                            break;
                        }
                    }
                }
        }
        keep[k] = (uint8_t)ok;
    }
    status = 0;
done:
    grid_free(&g);
    free(start);
    free(items);
    free(fill);
    return status;
}
