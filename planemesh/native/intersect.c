/* Self-intersections of a triangle mesh with exact predicates (planemesh.intersections).
 *
 * Two faces intersect when their closed triangles share a point that their common vertices do not explain:
 *   - no common vertex: any common point (touching counts);
 *   - one common vertex s: a common point other than s (the edge opposite s of one triangle meets the other
 *     triangle: the intersection of two triangles through s is a segment or polygon from s whose far end lies
 *     on one of the two opposite edges);
 *   - a common edge: the two triangles are coplanar and lie on the same side of it (a fold onto itself);
 *   - three common vertices: always (a duplicate face).
 * Faces with a repeated vertex or no area (three collinear corners, exactly) intersect nothing.
 *
 * Every decision is the sign of a 3x3 determinant (orient3d) or of its projection (orient2d), evaluated in
 * double precision where an error bound proves the sign and otherwise exactly, in expansion arithmetic
 * (Shewchuk's two-sum and two-product; the products by fma): the answer is the one of the real numbers the
 * doubles hold, on any CPU.  A pair is a candidate when the faces' bounding boxes overlap; boxes are bucketed
 * in a uniform grid, and a pair is tested only in the cell holding the low corner of its boxes' overlap.
 *
 * Plain C99, no Python headers: compiled into planemesh.native._kernels at install time (kernels.h).
 */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "kernels.h"

typedef int64_t i64;

/* ---------------------------------------------------------------------------------------------------- */
/* exact arithmetic: nonoverlapping expansions, smallest component first */

enum { EXP_MAX = 256 };

static void two_sum(double a, double b, double *x, double *y) {
    double s = a + b, bv = s - a, av = s - bv;
    *x = s;
    *y = (a - av) + (b - bv);
}

static void two_diff(double a, double b, double *x, double *y) {
    double s = a - b, bv = a - s, av = s + bv;
    *x = s;
    *y = (a - av) + (bv - b);
}

/* h = e + b; returns the length of h (zeros dropped) */
static int grow(int n, const double *e, double b, double *h) {
    int k = 0;
    double q = b, hh;
    for (int i = 0; i < n; i++) {
        two_sum(q, e[i], &q, &hh);
        if (hh != 0.0) h[k++] = hh;
    }
    if (q != 0.0 || k == 0) h[k++] = q;
    return k;
}

/* h = e + f */
static int add(int ne, const double *e, int nf, const double *f, double *h) {
    double tmp[EXP_MAX];
    int n = ne;
    memcpy(h, e, (size_t)ne * sizeof(double));
    for (int j = 0; j < nf; j++) {
        n = grow(n, h, f[j], tmp);
        memcpy(h, tmp, (size_t)n * sizeof(double));
    }
    return n;
}

/* h = e * b */
static int scale(int n, const double *e, double b, double *h) {
    int k = 0;
    double q, hh, p1, p0, s;
    p1 = e[0] * b;
    p0 = fma(e[0], b, -p1);
    q = p1;
    if (p0 != 0.0) h[k++] = p0;
    for (int i = 1; i < n; i++) {
        p1 = e[i] * b;
        p0 = fma(e[i], b, -p1);
        two_sum(q, p0, &s, &hh);
        if (hh != 0.0) h[k++] = hh;
        two_sum(p1, s, &q, &hh);  /* p1 and s do not overlap in magnitude order: a plain two-sum is exact */
        if (hh != 0.0) h[k++] = hh;
    }
    if (q != 0.0 || k == 0) h[k++] = q;
    return k;
}

/* h = e * f */
static int mul(int ne, const double *e, int nf, const double *f, double *h) {
    double t[EXP_MAX], acc[EXP_MAX];
    int n = 1;
    acc[0] = 0.0;
    for (int j = 0; j < nf; j++) {
        int nt = scale(ne, e, f[j], t);
        n = add(n, acc, nt, t, h);
        memcpy(acc, h, (size_t)n * sizeof(double));
    }
    memcpy(h, acc, (size_t)n * sizeof(double));
    return n;
}

static int sign_of(int n, const double *e) {
    double top = e[n - 1];
    return (top > 0) - (top < 0);
}

/* exact det [u; v; w] of three rows given as two-component expansions (u[k] is x, y or z) */
static int det3_exact(const double u[3][2], const double v[3][2], const double w[3][2]) {
    static const int perm[6][3] = {{0, 1, 2}, {1, 2, 0}, {2, 0, 1}, {0, 2, 1}, {1, 0, 2}, {2, 1, 0}};
    double a[EXP_MAX], b[EXP_MAX], sum[EXP_MAX], tmp[EXP_MAX];
    int ns = 1;
    sum[0] = 0.0;
    for (int p = 0; p < 6; p++) {
        int na = mul(2, u[perm[p][0]], 2, v[perm[p][1]], a);
        int nb = mul(na, a, 2, w[perm[p][2]], b);
        if (p >= 3)
            for (int i = 0; i < nb; i++) b[i] = -b[i];
        ns = add(ns, sum, nb, b, tmp);
        memcpy(sum, tmp, (size_t)ns * sizeof(double));
    }
    return sign_of(ns, sum);
}

/* the sign of the exact sum of n doubles (n <= 64): an expansion grown term by term */
static int sum_sign(int n, const double *terms) {
    double e[72], h[72];
    int m = 1;
    e[0] = 0.0;
    for (int i = 0; i < n; i++) {
        m = grow(m, e, terms[i], h);
        memcpy(e, h, (size_t)m * sizeof(double));
    }
    return sign_of(m, e);
}

/* the terms of a * b exactly (two of them, by fma) */
static int prod_terms(double a, double b, double *out) {
    double p = a * b;
    out[0] = p;
    out[1] = fma(a, b, -p);
    return 2;
}

/* sign of det [b - a; c - a; x - a]: x above (+), on (0) or below (-) the plane of a, b, c (right hand) */
static int orient3(const double *a, const double *b, const double *c, const double *x) {
    double u[3], v[3], w[3];
    for (int k = 0; k < 3; k++) {
        u[k] = b[k] - a[k];
        v[k] = c[k] - a[k];
        w[k] = x[k] - a[k];
    }
    double m0 = v[1] * w[2] - v[2] * w[1], m1 = v[2] * w[0] - v[0] * w[2], m2 = v[0] * w[1] - v[1] * w[0];
    double det = u[0] * m0 + u[1] * m1 + u[2] * m2;
    double perm = fabs(u[0]) * (fabs(v[1] * w[2]) + fabs(v[2] * w[1])) +
                  fabs(u[1]) * (fabs(v[2] * w[0]) + fabs(v[0] * w[2])) +
                  fabs(u[2]) * (fabs(v[0] * w[1]) + fabs(v[1] * w[0]));
    double bound = 1e-14 * perm; /* far above the rounding of this evaluation (about 8 ulps of perm) */
    if (det > bound) return 1;
    if (det < -bound) return -1;
    double U[3][2], V[3][2], W[3][2];
    int exact = 1;
    for (int k = 0; k < 3; k++) {
        two_diff(b[k], a[k], &U[k][1], &U[k][0]);
        two_diff(c[k], a[k], &V[k][1], &V[k][0]);
        two_diff(x[k], a[k], &W[k][1], &W[k][0]);
        exact &= U[k][0] == 0.0 && V[k][0] == 0.0 && W[k][0] == 0.0;
    }
    if (exact) { /* the differences are exact (near points): 6 triple products, 4 exact terms each */
        static const int perm[6][3] = {{0, 1, 2}, {1, 2, 0}, {2, 0, 1}, {0, 2, 1}, {1, 0, 2}, {2, 1, 0}};
        double t[24], pq[2];
        int n = 0;
        for (int q = 0; q < 6; q++) {
            double sgn = q < 3 ? 1.0 : -1.0;
            prod_terms(u[perm[q][0]], v[perm[q][1]], pq);
            for (int r = 0; r < 2; r++) n += prod_terms(sgn * pq[r], w[perm[q][2]], t + n);
        }
        return sum_sign(n, t);
    }
    return det3_exact(U, V, W);
}

/* sign of the 2D orientation of a, b, c projected along axis `drop` (coordinates (i, j) kept, in order) */
static int orient2(const double *a, const double *b, const double *c, int drop) {
    int i = drop == 0 ? 1 : 0, j = drop == 2 ? 1 : 2;
    double ux = b[i] - a[i], uy = b[j] - a[j], vx = c[i] - a[i], vy = c[j] - a[j];
    double det = ux * vy - uy * vx;
    double bound = 1e-14 * (fabs(ux * vy) + fabs(uy * vx));
    if (det > bound) return 1;
    if (det < -bound) return -1;
    double U[2][2], V[2][2], p[EXP_MAX], q[EXP_MAX], s[EXP_MAX];
    two_diff(b[i], a[i], &U[0][1], &U[0][0]);
    two_diff(b[j], a[j], &U[1][1], &U[1][0]);
    two_diff(c[i], a[i], &V[0][1], &V[0][0]);
    two_diff(c[j], a[j], &V[1][1], &V[1][0]);
    if (U[0][0] == 0.0 && U[1][0] == 0.0 && V[0][0] == 0.0 && V[1][0] == 0.0) { /* exact differences */
        double t[4];
        prod_terms(ux, vy, t);
        prod_terms(-uy, vx, t + 2);
        return sum_sign(4, t);
    }
    int np = mul(2, U[0], 2, V[1], p);
    int nq = mul(2, U[1], 2, V[0], q);
    for (int k = 0; k < nq; k++) q[k] = -q[k];
    int n = add(np, p, nq, q, s);
    return sign_of(n, s);
}

/* ---------------------------------------------------------------------------------------------------- */
/* predicates on closed simplices */

/* an axis along which the triangle a, b, c projects with nonzero area, or -1 (no area) */
static int projection_axis(const double *a, const double *b, const double *c) {
    double n[3], u[3], v[3];
    for (int k = 0; k < 3; k++) {
        u[k] = b[k] - a[k];
        v[k] = c[k] - a[k];
    }
    n[0] = fabs(u[1] * v[2] - u[2] * v[1]);
    n[1] = fabs(u[2] * v[0] - u[0] * v[2]);
    n[2] = fabs(u[0] * v[1] - u[1] * v[0]);
    int order[3] = {0, 1, 2};
    for (int s = 0; s < 2; s++) /* the largest first: the exact test below nearly always passes at once */
        for (int t = 0; t < 2 - s; t++)
            if (n[order[t]] < n[order[t + 1]]) {
                int x = order[t];
                order[t] = order[t + 1];
                order[t + 1] = x;
            }
    for (int t = 0; t < 3; t++)
        if (orient2(a, b, c, order[t]) != 0) return order[t];
    return -1;
}

/* closed 2D segments pq and rs (projected along drop) share a point */
static int segments_meet_2d(const double *p, const double *q, const double *r, const double *s, int drop) {
    int o1 = orient2(p, q, r, drop), o2 = orient2(p, q, s, drop);
    int o3 = orient2(r, s, p, drop), o4 = orient2(r, s, q, drop);
    if (o1 * o2 < 0 && o3 * o4 < 0) return 1;
    int i = drop == 0 ? 1 : 0, j = drop == 2 ? 1 : 2;
#define BETWEEN(a, b, x) \
    (fmin(a[i], b[i]) <= x[i] && x[i] <= fmax(a[i], b[i]) && fmin(a[j], b[j]) <= x[j] && x[j] <= fmax(a[j], b[j]))
    if (o1 == 0 && BETWEEN(p, q, r)) return 1;
    if (o2 == 0 && BETWEEN(p, q, s)) return 1;
    if (o3 == 0 && BETWEEN(r, s, p)) return 1;
    if (o4 == 0 && BETWEEN(r, s, q)) return 1;
#undef BETWEEN
    return 0;
}

/* point x in the closed 2D triangle a, b, c (nonzero area along drop) */
static int point_in_triangle_2d(const double *x, const double *a, const double *b, const double *c, int drop) {
    int s0 = orient2(a, b, x, drop), s1 = orient2(b, c, x, drop), s2 = orient2(c, a, x, drop);
    return !((s0 < 0 || s1 < 0 || s2 < 0) && (s0 > 0 || s1 > 0 || s2 > 0));
}

/* closed segment uv and closed triangle a, b, c (with area) share a point */
static int segment_meets_triangle(const double *u, const double *v, const double *a, const double *b,
                                  const double *c, int drop) {
    int ou = orient3(a, b, c, u), ov = orient3(a, b, c, v);
    if (ou * ov > 0) return 0;
    if (ou == 0 && ov == 0) { /* in the triangle's plane */
        if (point_in_triangle_2d(u, a, b, c, drop) || point_in_triangle_2d(v, a, b, c, drop)) return 1;
        return segments_meet_2d(u, v, a, b, drop) || segments_meet_2d(u, v, b, c, drop) ||
               segments_meet_2d(u, v, c, a, drop);
    }
    /* the segment meets the plane in one point: inside the triangle when the line uv passes through it */
    int s0 = orient3(u, v, a, b), s1 = orient3(u, v, b, c), s2 = orient3(u, v, c, a);
    return !((s0 < 0 || s1 < 0 || s2 < 0) && (s0 > 0 || s1 > 0 || s2 > 0));
}

static const double *corner(const double *v, const i64 *f, int k) { return v + 3 * f[k]; }

/* closed 2D triangles (both with area along drop) share a point */
static int triangles_meet_2d(const double *const *F, const double *const *G, int drop) {
    for (int k = 0; k < 3; k++)
        for (int l = 0; l < 3; l++)
            if (segments_meet_2d(F[k], F[(k + 1) % 3], G[l], G[(l + 1) % 3], drop)) return 1;
    return point_in_triangle_2d(F[0], G[0], G[1], G[2], drop) || point_in_triangle_2d(G[0], F[0], F[1], F[2], drop);
}

/* A quick, exact rejection in the projection along F's axis (where F has area): two triangles whose shadows meet
 * at most where the 3D rules allow cannot meet in 3D either, since a common point x of the two triangles other
 * than their common vertices casts a shadow other than theirs (x - s along the axis would put a segment of that
 * direction in F, which has area in the shadow).  Neighbours in a mesh are nearly coplanar, where the 3D
 * predicates need exact arithmetic; in the shadow they are well apart.  Returns 1 when the pair is certainly
 * apart, 0 when the 3D test must decide. */
/* some edge line of F or G has the other triangle strictly on its outer side (in the shadow along drop): the
 * shadows are apart (2D triangles are disjoint exactly when one of their six edge lines separates them); a
 * line through a common vertex separates when it has the other's two far corners strictly outside.  Cheap:
 * mesh neighbours are nearly always separated by the first lines tried. */
static int edge_separated(const double *const *F, const double *const *G, int drop) {
    const double *const *T[2] = {F, G};
    for (int w = 0; w < 2; w++) {
        const double *const *A = T[w], *const *B = T[1 - w];
        int side = orient2(A[0], A[1], A[2], drop); /* A lies on this side of each of its edge lines */
        for (int k = 0; k < 3; k++) {
            const double *a = A[k], *b = A[(k + 1) % 3];
            int out = 1;
            for (int l = 0; l < 3 && out; l++) {
                if (B[l] == a || B[l] == b) continue; /* a common vertex lies on the line */
                out = orient2(a, b, B[l], drop) * side < 0;
            }
            if (out) return 1;
        }
    }
    return 0;
}

static int apart_in_shadow(const double *const *F, const double *const *G, const int *fi, const int *gi, int shared,
                           int drop) {
    if (orient2(G[0], G[1], G[2], drop) == 0) return 0; /* G's shadow has no area: the 3D test decides */
    if (shared < 2 && edge_separated(F, G, drop)) return 1;
    if (shared == 2) { /* the corners off the common edge on opposite sides of it */
        int cf = 3 - fi[0] - fi[1], cg = 3 - gi[0] - gi[1];
        const double *a = F[fi[0]], *b = F[fi[1]];
        return orient2(a, b, F[cf], drop) * orient2(a, b, G[cg], drop) < 0;
    }
    if (shared == 1) { /* the opposite edges miss the other shadows */
        int s = fi[0], t = gi[0];
        const double *f1 = F[(s + 1) % 3], *f2 = F[(s + 2) % 3], *g1 = G[(t + 1) % 3], *g2 = G[(t + 2) % 3];
        int meet = point_in_triangle_2d(f1, G[0], G[1], G[2], drop) || point_in_triangle_2d(f2, G[0], G[1], G[2], drop) ||
                   point_in_triangle_2d(g1, F[0], F[1], F[2], drop) || point_in_triangle_2d(g2, F[0], F[1], F[2], drop);
        for (int l = 0; l < 3 && !meet; l++) meet = segments_meet_2d(f1, f2, G[l], G[(l + 1) % 3], drop);
        for (int k = 0; k < 3 && !meet; k++) meet = segments_meet_2d(g1, g2, F[k], F[(k + 1) % 3], drop);
        return !meet;
    }
    return !triangles_meet_2d(F, G, drop);
}

/* the two faces intersect (the rules at the top of this file); axis: each one's projection axis (-1: none) */
static int faces_intersect(const double *v, const i64 *f, const i64 *g, int axis_f, int axis_g) {
    if (axis_f < 0 || axis_g < 0) return 0;
    int shared = 0, fi[3] = {-1, -1, -1}, gi[3] = {-1, -1, -1};
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            if (f[i] == g[j]) {
                fi[shared] = i;
                gi[shared] = j;
                shared++;
            }
    if (shared == 3) return 1;
    const double *F[3] = {corner(v, f, 0), corner(v, f, 1), corner(v, f, 2)};
    const double *G[3] = {corner(v, g, 0), corner(v, g, 1), corner(v, g, 2)};
    if (apart_in_shadow(F, G, fi, gi, shared, axis_f)) return 0;
    if (shared == 2) {
        int cf = 3 - fi[0] - fi[1], cg = 3 - gi[0] - gi[1]; /* the corners off the common edge */
        const double *a = F[fi[0]], *b = F[fi[1]];
        if (orient3(F[0], F[1], F[2], G[cg]) != 0) return 0;
        return orient2(a, b, F[cf], axis_f) == orient2(a, b, G[cg], axis_f);
    }
    if (shared == 1) {
        int s = fi[0], t = gi[0];
        return segment_meets_triangle(F[(s + 1) % 3], F[(s + 2) % 3], G[0], G[1], G[2], axis_g) ||
               segment_meets_triangle(G[(t + 1) % 3], G[(t + 2) % 3], F[0], F[1], F[2], axis_f);
    }
    /* no common vertex: one side of each plane for all of the other's corners rules it out at once */
    int s0 = orient3(F[0], F[1], F[2], G[0]), s1 = orient3(F[0], F[1], F[2], G[1]), s2 = orient3(F[0], F[1], F[2], G[2]);
    if (s0 == s1 && s1 == s2 && s0 != 0) return 0;
    int t0 = orient3(G[0], G[1], G[2], F[0]), t1 = orient3(G[0], G[1], G[2], F[1]), t2 = orient3(G[0], G[1], G[2], F[2]);
    if (t0 == t1 && t1 == t2 && t0 != 0) return 0;
    for (int k = 0; k < 3; k++) {
        if (segment_meets_triangle(F[k], F[(k + 1) % 3], G[0], G[1], G[2], axis_g)) return 1;
        if (segment_meets_triangle(G[k], G[(k + 1) % 3], F[0], F[1], F[2], axis_f)) return 1;
    }
    return 0;
}

/* the projection axis of face f (vertex ids into v), or -1 for a face with a repeated vertex or no area */
int face_axis(const double *v, const i64 *f) {
    if (f[0] == f[1] || f[1] == f[2] || f[0] == f[2]) return -1;
    return projection_axis(corner(v, f, 0), corner(v, f, 1), corner(v, f, 2));
}

/* the faces f and g (vertex ids into v, their axes af and ag from face_axis) intersect, by the rules at the top
 * of this file: for callers that test a few pairs (the collapse kernel's check of a collapse's new faces) */
int faces_cross(const double *v, const i64 *f, const i64 *g, int af, int ag) {
    if (af < 0 || ag < 0) return 0;
    for (int k = 0; k < 3; k++) { /* boxes apart: no common point */
        double lf = fmin(v[3 * f[0] + k], fmin(v[3 * f[1] + k], v[3 * f[2] + k]));
        double hf = fmax(v[3 * f[0] + k], fmax(v[3 * f[1] + k], v[3 * f[2] + k]));
        double lg = fmin(v[3 * g[0] + k], fmin(v[3 * g[1] + k], v[3 * g[2] + k]));
        double hg = fmax(v[3 * g[0] + k], fmax(v[3 * g[1] + k], v[3 * g[2] + k]));
        if (hf < lg || hg < lf) return 0;
    }
    return faces_intersect(v, f, g, af, ag);
}

/* ---------------------------------------------------------------------------------------------------- */
/* candidates: a uniform grid of the faces' bounding boxes */

typedef struct Entry_ {
    i64 key, face;
} Entry;

static int by_key(const void *x, const void *y) {
    const Entry *a = x, *b = y;
    if (a->key != b->key) return a->key < b->key ? -1 : 1;
    return (a->face > b->face) - (a->face < b->face);
}

typedef struct {
    const double *v, *lo, *hi, *glo;
    const i64 *faces;
    int *axis; /* -2: not yet known (the sparse test works out a face's axis when it first meets it) */
    const uint8_t *query;
    double h;
    i64 cap, found, *pairs; /* pairs: this search's own buffer of cap pairs (grown; NULL after out of memory) */
    int oom;
    /* the work: the entries' cells [s0, s1) of the whole test, or the faces [s0, s1) of the sparse one */
    const struct Entry_ *ent;
    i64 m, side, s0, s1;
    int sparse;
    const i64 *hkey, *hfirst; /* the sparse test's cells: key -> first entry, open addressing */
    i64 hmask;
} Search;

static i64 cell_hash(i64 key, i64 mask) { return (i64)(((uint64_t)key * 0x9E3779B97F4A7C15ULL) >> 17) & mask; }

/* test the pair (a, b) met in cell (cx, cy, cz): counted there only when that cell holds the low corner of the
 * boxes' overlap (so once however many cells the two share) */
static void test_pair(Search *S, i64 a, i64 b, i64 cx, i64 cy, i64 cz) {
    i64 own[3];
    for (int k = 0; k < 3; k++) {
        double l = fmax(S->lo[3 * a + k], S->lo[3 * b + k]), u = fmin(S->hi[3 * a + k], S->hi[3 * b + k]);
        if (l > u) return;
        own[k] = (i64)floor((l - S->glo[k]) / S->h);
    }
    if (own[0] != cx || own[1] != cy || own[2] != cz) return;
    if (!faces_intersect(S->v, S->faces + 3 * a, S->faces + 3 * b, S->axis[a], S->axis[b])) return;
    if (S->found == S->cap) {
        i64 cap = S->cap ? 2 * S->cap : 256;
        i64 *grown = realloc(S->pairs, (size_t)cap * 2 * sizeof(i64));
        if (!grown) {
            S->oom = 1;
            return;
        }
        S->pairs = grown;
        S->cap = cap;
    }
    S->pairs[2 * S->found] = a < b ? a : b;
    S->pairs[2 * S->found + 1] = a < b ? b : a;
    S->found++;
}

/* one thread's share: whole cells of the sorted entries, or faces looking their cells up */
static void *search_run(void *arg) {
    Search *S = arg;
    const Entry *ent = S->ent;
    const uint8_t *query = S->query;
    i64 m = S->m, side = S->side;
    if (!S->sparse) {
        for (i64 s = S->s0; s < S->s1 && !S->oom;) {
            i64 e = s;
            while (e < S->s1 && ent[e].key == ent[s].key) e++;
            i64 key = ent[s].key, cz = key % side, cy = (key / side) % side, cx = key / side / side;
            int any = !query;
            for (i64 p = s; p < e && !any; p++) any = query[ent[p].face] != 0;
            if (!any) { /* no face of interest in the cell: none of its pairs is asked for */
                s = e;
                continue;
            }
            for (i64 p = s; p < e; p++)
                for (i64 q = p + 1; q < e; q++)
                    if (!query || query[ent[p].face] || query[ent[q].face]) test_pair(S, ent[p].face, ent[q].face, cx, cy, cz);
            s = e;
        }
        return NULL;
    }
    for (i64 b = S->s0; b < S->s1 && !S->oom; b++) {
        if (S->axis[b] == -2) {
            const i64 *f = S->faces + 3 * b;
            int degenerate = f[0] == f[1] || f[1] == f[2] || f[0] == f[2];
            S->axis[b] = degenerate ? -1 : projection_axis(S->v + 3 * f[0], S->v + 3 * f[1], S->v + 3 * f[2]);
        }
        if (S->axis[b] < 0) continue;
        i64 c0[3], c1[3];
        for (int k = 0; k < 3; k++) {
            c0[k] = (i64)floor((S->lo[3 * b + k] - S->glo[k]) / S->h);
            c1[k] = (i64)floor((S->hi[3 * b + k] - S->glo[k]) / S->h);
        }
        for (i64 x = c0[0]; x <= c1[0]; x++)
            for (i64 y = c0[1]; y <= c1[1]; y++)
                for (i64 z = c0[2]; z <= c1[2]; z++) {
                    i64 key = (x * side + y) * side + z, l = -1;
                    for (i64 at = cell_hash(key, S->hmask); S->hkey[at] >= 0; at = (at + 1) & S->hmask)
                        if (S->hkey[at] == key) {
                            l = S->hfirst[at];
                            break;
                        }
                    for (i64 p = l; p >= 0 && p < m && ent[p].key == key; p++) {
                        i64 a = ent[p].face;
                        /* a flagged pair is met from both sides: once, from its larger face */
                        if (a == b || (query[b] && b < a)) continue;
                        test_pair(S, a, b, x, y, z);
                    }
                }
    }
    return NULL;
}

static i64 cells_of(const double *lo, const double *hi, const double *glo, double h, i64 t) {
    i64 cells = 1;
    for (int k = 0; k < 3; k++)
        cells *= (i64)floor((hi[3 * t + k] - glo[k]) / h) - (i64)floor((lo[3 * t + k] - glo[k]) / h) + 1;
    return cells;
}

/* Returns the number of intersecting pairs found (pairs[0..2*min(count, cap)) filled with (i, j), i < j, in
 * no particular order), -1 when out of memory, -2 on a face index out of range.  query: (nf) flags or NULL;
 * with it, only pairs with at least one flagged face are tested.  threads: POSIX threads sharing the tests
 * (the same pairs, in an order that depends on the count). */
i64 self_intersections(i64 nv, const double *v, i64 nf, const i64 *faces, const uint8_t *query, i64 cap,
                       i64 *pairs, i64 threads) {
    for (i64 t = 0; t < 3 * nf; t++)
        if (faces[t] < 0 || faces[t] >= nv) return -2;
    if (nf < 2) return 0;
    double *lo = malloc((size_t)nf * 3 * sizeof(double)), *hi = malloc((size_t)nf * 3 * sizeof(double));
    int *axis = malloc((size_t)nf * sizeof(int));
    if (!lo || !hi || !axis) {
        free(lo);
        free(hi);
        free(axis);
        return -1;
    }
    double glo[3] = {INFINITY, INFINITY, INFINITY}, ghi[3] = {-INFINITY, -INFINITY, -INFINITY}, size = 0.0;
    i64 used = 0;
    i64 n_query = 0;
    if (query)
        for (i64 t = 0; t < nf; t++) n_query += query[t] != 0;
    int lazy = query && 4 * n_query < nf; /* few faces of interest: the others' axes when met */
    for (i64 t = 0; t < nf; t++) {
        const i64 *f = faces + 3 * t;
        int degenerate = f[0] == f[1] || f[1] == f[2] || f[0] == f[2];
        if (degenerate) axis[t] = -1;
        else if (lazy && !query[t]) axis[t] = -2;
        else axis[t] = projection_axis(v + 3 * f[0], v + 3 * f[1], v + 3 * f[2]);
        for (int k = 0; k < 3; k++) {
            double a = v[3 * f[0] + k], b = v[3 * f[1] + k], c = v[3 * f[2] + k];
            lo[3 * t + k] = fmin(a, fmin(b, c));
            hi[3 * t + k] = fmax(a, fmax(b, c));
        }
        if (axis[t] == -1) continue;
        used++;
        for (int k = 0; k < 3; k++) {
            glo[k] = fmin(glo[k], lo[3 * t + k]);
            ghi[k] = fmax(ghi[k], hi[3 * t + k]);
            size += hi[3 * t + k] - lo[3 * t + k];
        }
    }
    i64 found = 0;
    Entry *ent = NULL;
    if (used < 2) goto done;
    /* cells about twice the mean box side; coarser where the boxes would fill too many cells */
    double h = 2.0 * size / (3.0 * (double)used), ext = fmax(ghi[0] - glo[0], fmax(ghi[1] - glo[1], ghi[2] - glo[2]));
    if (!(h > 0)) h = ext > 0 ? ext : 1.0;
    h = fmax(h, ext / 1.0e5); /* at most 1e5 cells a side: keys stay in range */
    /* with few flagged faces, only they go into the grid, and every face looks its cells up in it */
    n_query = 0;
    if (query)
        for (i64 t = 0; t < nf; t++) n_query += query[t] && axis[t] >= 0;
    int sparse = lazy && 4 * n_query < used;
    if (!sparse)
        for (i64 t = 0; t < nf; t++)
            if (axis[t] == -2) axis[t] = projection_axis(corner(v, faces + 3 * t, 0), corner(v, faces + 3 * t, 1), corner(v, faces + 3 * t, 2));
    i64 n_ent = 0;
    for (int attempt = 0;; attempt++) {
        i64 lookups = 0;
        n_ent = 0;
        for (i64 t = 0; t < nf; t++) {
            if (axis[t] == -1) continue;
            i64 cells = cells_of(lo, hi, glo, h, t);
            lookups += cells;
            if (!sparse || query[t]) n_ent += cells;
        }
        if ((n_ent <= 16 * (sparse ? n_query : used) && lookups <= 16 * used) || attempt > 40) break;
        h *= 2.0;
    }
    ent = malloc((size_t)n_ent * sizeof(Entry));
    if (!ent) {
        found = -1;
        goto done;
    }
    i64 side = (i64)floor(ext / h) + 2, m = 0;
    for (i64 t = 0; t < nf; t++) {
        if (axis[t] < 0 || (sparse && !query[t])) continue;
        i64 c0[3], c1[3];
        for (int k = 0; k < 3; k++) {
            c0[k] = (i64)floor((lo[3 * t + k] - glo[k]) / h);
            c1[k] = (i64)floor((hi[3 * t + k] - glo[k]) / h);
        }
        for (i64 x = c0[0]; x <= c1[0]; x++)
            for (i64 y = c0[1]; y <= c1[1]; y++)
                for (i64 z = c0[2]; z <= c1[2]; z++) {
                    ent[m].key = (x * side + y) * side + z;
                    ent[m].face = t;
                    m++;
                }
    }
    qsort(ent, (size_t)m, sizeof(Entry), by_key);
    i64 hmask = 0, *hkey = NULL, *hfirst = NULL;
    if (sparse) { /* each cell's first entry by its key */
        hmask = 1023;
        while (hmask < 2 * m) hmask = 2 * hmask + 1;
        hkey = malloc((size_t)(hmask + 1) * sizeof(i64));
        hfirst = malloc((size_t)(hmask + 1) * sizeof(i64));
        if (!hkey || !hfirst) {
            free(hkey);
            free(hfirst);
            found = -1;
            goto done;
        }
        memset(hkey, 0xff, (size_t)(hmask + 1) * sizeof(i64));
        for (i64 e = 0; e < m; e++) {
            if (e > 0 && ent[e].key == ent[e - 1].key) continue;
            i64 at = cell_hash(ent[e].key, hmask);
            while (hkey[at] >= 0) at = (at + 1) & hmask;
            hkey[at] = ent[e].key;
            hfirst[at] = e;
        }
    }
    /* the work in threads: the whole test's cells, or the sparse test's faces, in contiguous shares */
    int n_t = threads < 1 ? 1 : (threads > 64 ? 64 : (int)threads);
    if ((sparse ? nf : m) < 4096) n_t = 1;
    Search S[64];
    pthread_t tid[64];
    int started[64] = {0};
    i64 total = sparse ? nf : m;
    for (int t = 0; t < n_t; t++) {
        S[t] = (Search){v, lo, hi, glo, faces, axis, query, h, 0, 0, NULL, 0, ent, m, side, 0, 0, sparse, hkey, hfirst, hmask};
        S[t].s0 = total * t / n_t;
        S[t].s1 = total * (t + 1) / n_t;
    }
    if (!sparse) /* shares start and end at a cell's first entry */
        for (int t = 1; t < n_t; t++) {
            i64 x = S[t].s0;
            while (x > 0 && x < m && ent[x].key == ent[x - 1].key) x++;
            S[t].s0 = x;
            S[t - 1].s1 = x;
        }
    for (int t = 1; t < n_t; t++) started[t] = pthread_create(&tid[t], NULL, search_run, &S[t]) == 0;
    search_run(&S[0]);
    for (int t = 1; t < n_t; t++) {
        if (started[t]) pthread_join(tid[t], NULL);
        else search_run(&S[t]);
    }
    found = 0;
    for (int t = 0; t < n_t; t++) {
        if (S[t].oom) found = -1;
        for (i64 k = 0; found >= 0 && k < S[t].found; k++, found++)
            if (found < cap) {
                pairs[2 * found] = S[t].pairs[2 * k];
                pairs[2 * found + 1] = S[t].pairs[2 * k + 1];
            }
        free(S[t].pairs);
    }
    free(hkey);
    free(hfirst);
    goto done;
done:
    free(ent);
    free(lo);
    free(hi);
    free(axis);
    return found;
}
