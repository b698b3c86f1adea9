/* Greedy half-edge collapses of the concise seams (planemesh.refine.concise), one at a time, cheapest first.
 *
 * The same rules as the vectorised rounds of concise.py (see its module docstring): a collapse u -> w is
 * a candidate by topology and planes (u removable, a disk or half-disk, w on all of u's planes, the link
 * condition, open borders only along themselves), and is allowed when it flips no face, makes no sliver
 * worse than the fan had, no edge longer than u's cap, and keeps the bound on the distance to the input
 * within the tolerance.  Here the cheapest allowed collapse of the whole region goes first (ties by the
 * vertices' position rank), and only the vertices within two rings of it are evaluated again: those
 * evaluations (and the first one of every vertex) are independent of each other, and run in threads when
 * asked; their results are queued in a fixed order, so the collapses do not depend on the thread count.
 *
 * Plain C99, no Python headers: compiled into planemesh.native._kernels at install time (kernels.h).
 */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <pthread.h>
#include <sched.h>
#include <stdint.h>

#include "kernels.h"
#include <stdlib.h>
#include <string.h>

typedef int64_t i64;

static const double PI = 3.14159265358979323846;

/* p = realloc(p, count elements); returns -1 from the calling function when out of memory */
#define RESIZE(p, count)                                            \
    do {                                                            \
        void *resized_ = realloc((p), (size_t)(count) * sizeof *(p)); \
        if (!resized_) return -1;                                   \
        (p) = resized_;                                             \
    } while (0)

/* A hash grid of the faces' bounding boxes for the crossing check of a collapse's new faces: cells of side h,
 * each a growing list of face ids; a face changed by a collapse is added to the cells of its new box (its old
 * entries stay, stale: the box test of faces_cross drops them) */
typedef struct {
    i64 key, n, cap, *ids;
} Cell;

typedef struct {
    Cell *cells;
    i64 mask, used;
    double lo[3], h;
    i64 side;
} Grid;

static Cell *grid_cell(Grid *g, i64 key, int create) {
    i64 at = (i64)(((uint64_t)key * 0x9E3779B97F4A7C15ULL) >> 20) & g->mask;
    for (;;) {
        Cell *c = g->cells + at;
        if (c->key == key) return c;
        if (c->key < 0) {
            if (!create) return NULL;
            c->key = key;
            g->used++;
            return c;
        }
        at = (at + 1) & g->mask;
    }
}

static int grid_grow(Grid *g) {
    Grid bigger = *g;
    bigger.mask = 2 * g->mask + 1;
    bigger.used = 0;
    bigger.cells = malloc((size_t)(bigger.mask + 1) * sizeof(Cell));
    if (!bigger.cells) return -1;
    for (i64 i = 0; i <= bigger.mask; i++) bigger.cells[i] = (Cell){-1, 0, 0, NULL};
    for (i64 i = 0; i <= g->mask; i++)
        if (g->cells[i].key >= 0) *grid_cell(&bigger, g->cells[i].key, 1) = g->cells[i];
    free(g->cells);
    *g = bigger;
    return 0;
}

static void face_box(const double *v, const i64 *t, double *lo, double *hi) {
    for (int k = 0; k < 3; k++) {
        double a = v[3 * t[0] + k], b = v[3 * t[1] + k], c = v[3 * t[2] + k];
        lo[k] = fmin(a, fmin(b, c));
        hi[k] = fmax(a, fmax(b, c));
    }
}

static void cell_range(const Grid *g, const double *lo, const double *hi, i64 *c0, i64 *c1) {
    for (int k = 0; k < 3; k++) {
        c0[k] = (i64)floor((lo[k] - g->lo[k]) / g->h);
        c1[k] = (i64)floor((hi[k] - g->lo[k]) / g->h);
        if (c0[k] < 0) c0[k] = 0;
        if (c1[k] > g->side - 1) c1[k] = g->side - 1;
    }
}

static int grid_add(Grid *g, const double *v, const i64 *t, i64 f) {
    double lo[3], hi[3];
    i64 c0[3], c1[3];
    face_box(v, t, lo, hi);
    cell_range(g, lo, hi, c0, c1);
    for (i64 x = c0[0]; x <= c1[0]; x++)
        for (i64 y = c0[1]; y <= c1[1]; y++)
            for (i64 z = c0[2]; z <= c1[2]; z++) {
                if (2 * (g->used + 1) > g->mask && grid_grow(g)) return -1;
                Cell *c = grid_cell(g, (x * g->side + y) * g->side + z, 1);
                if (c->n == c->cap) {
                    i64 cap = c->cap ? 2 * c->cap : 4;
                    i64 *ids = realloc(c->ids, (size_t)cap * sizeof(i64));
                    if (!ids) return -1;
                    c->ids = ids;
                    c->cap = cap;
                }
                c->ids[c->n++] = f;
            }
    return 0;
}

/* the grid of the live faces: cells about twice the mean box side, at most 1e5 a side */
static int grid_start(Grid *g, const double *v, const i64 *faces, const uint8_t *alive, i64 nf) {
    double hi[3] = {-INFINITY, -INFINITY, -INFINITY}, sum = 0.0;
    i64 live = 0;
    for (int k = 0; k < 3; k++) g->lo[k] = INFINITY;
    for (i64 f = 0; f < nf; f++) {
        if (!alive[f]) continue;
        double a[3], b[3];
        face_box(v, faces + 3 * f, a, b);
        for (int k = 0; k < 3; k++) {
            g->lo[k] = fmin(g->lo[k], a[k]);
            hi[k] = fmax(hi[k], b[k]);
        }
        sum += fmax(b[0] - a[0], fmax(b[1] - a[1], b[2] - a[2]));
        live++;
    }
    double ext = live ? fmax(hi[0] - g->lo[0], fmax(hi[1] - g->lo[1], hi[2] - g->lo[2])) : 1.0;
    g->h = live ? 2.0 * sum / (double)live : 1.0;
    if (!(g->h > 0)) g->h = ext > 0 ? ext : 1.0;
    g->h = fmax(g->h, ext / 1.0e5);
    g->side = (i64)floor(ext / g->h) + 2;
    g->mask = 1023;
    while (g->mask < 4 * live) g->mask = 2 * g->mask + 1;
    g->used = 0;
    g->cells = malloc((size_t)(g->mask + 1) * sizeof(Cell));
    if (!g->cells) return -1;
    for (i64 i = 0; i <= g->mask; i++) g->cells[i] = (Cell){-1, 0, 0, NULL};
    for (i64 f = 0; f < nf; f++)
        if (alive[f] && grid_add(g, v, faces + 3 * f, f)) return -1;
    return 0;
}

static void grid_free(Grid *g) {
    if (!g->cells) return;
    for (i64 i = 0; i <= g->mask; i++) free(g->cells[i].ids);
    free(g->cells);
    g->cells = NULL;
}

typedef struct {
    const double *v, *origin, *cap;
    const i64 *member, *rank;
    const uint8_t *frozen;
    i64 *faces;
    uint8_t *alive, *removable;
    double *err;
    double tol, cos_turn, min_cot, size, tiny, unit;
    /* corners (3 f + j) around each vertex, as singly linked lists; dead faces are unlinked lazily */
    i64 *head, *next;
    /* scratch */
    i64 *fan, *fan2, *nb, *nb2;
    int *cnt, *cnt2;
    double *n0, *l0, *a0; /* a0: cotangents of the smallest angles */
    i64 cap_fan, cap_nb;
    i64 *stamp, tick, *version;
    i64 *deg; /* live faces around each vertex (its list also holds dead corners until walked) */
    /* a vertex with more faces is neither removed nor a target, and its ring is not walked after a collapse
     * next to it: a hub of a million faces must not make every collapse around it cost a million */
    i64 max_fan;
    int use_cache; /* 0: no cache of allowed collapses (tests) */
    /* per vertex: its queued collapse, whether it must be evaluated again first, whether it is in the
     * fan of the last collapse (in_fan == tick) */
    i64 *target, *in_fan;
    i64 *mark[2], token[2];
    int *slot[2];
    double *cost;
    uint8_t *dirty;
    i64 *touched, n_touched, cap_touched;
    /* per vertex: the neighbour slots (bits, the first 64) whose collapse its last evaluation found flipping
     * a face, making a sliver worse or passing the tolerance (geometry() works from the fan and the two
     * positions alone, and the absorbed error only grows), valid while fan_version is what it was then: a
     * vertex's fan changes only when a collapse's fan holds it, and its neighbours keep their slots until
     * then */
    uint64_t *refused;
    i64 *refused_at, *fan_version;
    /* per removable vertex (slot_of: its row, -1 for the others), for its first SLOTS neighbour slots while
     * its fan is as it was at refused_at: the distance bound of an allowed collapse into that neighbour
     * (near) and the neighbour's fan_version when its topology was checked (near_w; -1: none known) */
    i64 *slot_of, *near_w;
    double *near;
    i64 *face_tick; /* per face: the tick of the collapse whose fan holds it (its crossing check skips those) */
    Grid grid;      /* the faces' boxes, for that check */
    int8_t *face_axis; /* each face's projection axis, -2 until known (again after a collapse changes it) */
} Ctx;

enum { SLOTS = 8 };

typedef struct {
    double key;
    i64 rank, u, ver;
} Entry;

typedef struct {
    Entry *a;
    i64 size, capacity;
} Heap;

static int less(const Entry *x, const Entry *y) {
    if (x->key != y->key) return x->key < y->key;
    return x->rank < y->rank;
}

static int heap_push(Heap *h, Entry e) {
    if (h->size == h->capacity) {
        h->capacity = h->capacity ? 2 * h->capacity : 1024;
        RESIZE(h->a, h->capacity);
    }
    i64 i = h->size++;
    while (i > 0) {
        i64 p = (i - 1) / 2;
        if (!less(&e, &h->a[p])) break;
        h->a[i] = h->a[p];
        i = p;
    }
    h->a[i] = e;
    return 0;
}

static Entry heap_pop(Heap *h) {
    Entry top = h->a[0], last = h->a[--h->size];
    i64 i = 0;
    for (;;) {
        i64 c = 2 * i + 1;
        if (c >= h->size) break;
        if (c + 1 < h->size && less(&h->a[c + 1], &h->a[c])) c++;
        if (!less(&h->a[c], &last)) break;
        h->a[i] = h->a[c];
        i = c;
    }
    if (h->size) h->a[i] = last;
    return top;
}

static int grow(Ctx *c, i64 need_fan, i64 need_nb) {
    if (need_fan > c->cap_fan) {
        i64 k = need_fan * 2;
        RESIZE(c->fan, k);
        RESIZE(c->fan2, k);
        RESIZE(c->n0, 3 * k);
        RESIZE(c->l0, k);
        RESIZE(c->a0, k);
        c->cap_fan = k;
    }
    if (need_nb > c->cap_nb) {
        i64 k = need_nb * 2;
        RESIZE(c->nb, k);
        RESIZE(c->nb2, k);
        RESIZE(c->cnt, k);
        RESIZE(c->cnt2, k);
        c->cap_nb = k;
    }
    return 0;
}

/* the live faces around y into out (grown as needed: out is c->fan or c->fan2); reads the lists only (the
 * evaluations of a batch run in threads), dead corners are skipped (prune() drops them) */
static i64 gather(Ctx *c, i64 y, int second) {
    i64 m = 0;
    for (i64 k = c->head[y]; k >= 0; k = c->next[k]) {
        i64 f = k / 3;
        if (!c->alive[f] || c->faces[k] != y) continue;
        if (m >= c->cap_fan && grow(c, m + 1, 0)) return -1;
        (second ? c->fan2 : c->fan)[m++] = f;
    }
    return m;
}

/* drop the dead corners from y's list (only the vertices of a collapse's fan gain any) */
static void prune(Ctx *c, i64 y) {
    i64 *link = &c->head[y];
    while (*link >= 0) {
        i64 k = *link;
        if (!c->alive[k / 3] || c->faces[k] != y)
            *link = c->next[k];
        else
            link = &c->next[k];
    }
}

/* the distinct neighbours of y over the faces fan[0..m) and the faces on each edge y-nb; side 0 or 1 keeps
 * its own map from vertex to slot (mark[x] == the call's token: x is nb[slot[x]]) for lookups after */
static i64 neighbours(Ctx *c, i64 y, const i64 *fan, i64 m, int side) {
    i64 k = 0, token = ++c->token[side];
    i64 *nb = side ? c->nb2 : c->nb, *mark = c->mark[side];
    int *cnt = side ? c->cnt2 : c->cnt, *slot = c->slot[side];
    for (i64 i = 0; i < m; i++) {
        const i64 *t = c->faces + 3 * fan[i];
        for (int j = 0; j < 3; j++) {
            i64 x = t[j];
            if (x == y) continue;
            if (mark[x] != token) {
                mark[x] = token;
                slot[x] = (int)k;
                nb[k] = x;
                cnt[k++] = 0;
            }
            cnt[slot[x]]++;
        }
    }
    return k;
}

static void cross3(const double *a, const double *b, const double *o, double *out) {
    double ax = a[0] - o[0], ay = a[1] - o[1], az = a[2] - o[2];
    double bx = b[0] - o[0], by = b[1] - o[1], bz = b[2] - o[2];
    out[0] = ay * bz - az * by;
    out[1] = az * bx - ax * bz;
    out[2] = ax * by - ay * bx;
}

static double dot3(const double *a, const double *b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

/* the cotangent of the smallest corner angle of a triangle (+inf when degenerate): the angle is
 * atan2(|n|, c) with c the largest corner dot (as trimetrics.corner_min_angles), falling as c / |n| grows */
static double corner_max_cot(const double *p0, const double *p1, const double *p2, double len_n) {
    double e0[3], e1[3], e2[3];
    for (int j = 0; j < 3; j++) {
        e0[j] = p1[j] - p0[j];
        e1[j] = p2[j] - p1[j];
        e2[j] = p0[j] - p2[j];
    }
    double cmax = -dot3(e0, e2), t = -dot3(e0, e1);
    if (t > cmax) cmax = t;
    t = -dot3(e1, e2);
    if (t > cmax) cmax = t;
    if (cmax < 0.0) cmax = 0.0;
    return len_n > 0.0 ? cmax / len_n : INFINITY;
}

static double clip01(double t) {
    if (t != t) return 0.0;
    return t < 0.0 ? 0.0 : (t > 1.0 ? 1.0 : t);
}

static double dist_to(const double *p, const double *q) {
    double d0 = p[0] - q[0], d1 = p[1] - q[1], d2 = p[2] - q[2];
    return sqrt(d0 * d0 + d1 * d1 + d2 * d2);
}

/* Ericson's regions, as trimetrics.point_triangle_distance */
static double point_triangle(const double *p, const double *a, const double *b, const double *c) {
    double ab[3], ac[3], ap[3], bp[3], cp[3], q[3];
    for (int j = 0; j < 3; j++) {
        ab[j] = b[j] - a[j];
        ac[j] = c[j] - a[j];
        ap[j] = p[j] - a[j];
        bp[j] = p[j] - b[j];
        cp[j] = p[j] - c[j];
    }
    double d1 = dot3(ab, ap), d2 = dot3(ac, ap), d3 = dot3(ab, bp), d4 = dot3(ac, bp);
    double d5 = dot3(ab, cp), d6 = dot3(ac, cp);
    double va = d3 * d6 - d5 * d4, vb = d5 * d2 - d1 * d6, vc = d1 * d4 - d3 * d2;
    double denom = va + vb + vc;
    double t, best;
    t = clip01(d1 / (d1 - d3));
    for (int j = 0; j < 3; j++) q[j] = a[j] + ab[j] * t;
    best = dist_to(p, q);
    t = clip01(d2 / (d2 - d6));
    for (int j = 0; j < 3; j++) q[j] = a[j] + ac[j] * t;
    double d = dist_to(p, q);
    if (d < best) best = d;
    t = clip01((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    for (int j = 0; j < 3; j++) q[j] = b[j] + (c[j] - b[j]) * t;
    d = dist_to(p, q);
    if (d < best) best = d;
    if (va >= 0 && vb >= 0 && vc >= 0 && denom > 0) {
        for (int j = 0; j < 3; j++) q[j] = a[j] + ab[j] * (vb / denom) + ac[j] * (vc / denom);
        d = dist_to(p, q);
        if (d < best) best = d;
    }
    return best;
}

static double segment(const double *p, const double *a, const double *b) {
    double ab[3], ap[3], r[3];
    for (int j = 0; j < 3; j++) {
        ab[j] = b[j] - a[j];
        ap[j] = p[j] - a[j];
    }
    double t = clip01(dot3(ap, ab) / dot3(ab, ab));
    for (int j = 0; j < 3; j++) r[j] = ap[j] - ab[j] * t;
    return sqrt(dot3(r, r));
}

static int has_plane(const i64 *m, i64 p) { return m[0] == p || m[1] == p || m[2] == p; }

/* every plane of member row a is in row b */
static int subset(const i64 *a, const i64 *b) {
    for (int j = 0; j < 3; j++)
        if (a[j] >= 0 && !has_plane(b, a[j])) return 0;
    return 1;
}

/* the face's three vertices are members of one plane */
static int face_on_plane(Ctx *c, const i64 *t) {
    const i64 *m0 = c->member + 3 * t[0];
    for (int j = 0; j < 3; j++) {
        i64 p = m0[j];
        if (p >= 0 && has_plane(c->member + 3 * t[1], p) && has_plane(c->member + 3 * t[2], p)) return 1;
    }
    return 0;
}

/* the distance bound of u -> w (x: u's other border neighbour, -1 inside), or INFINITY where not allowed;
 * fan: u's m faces with their old normals, lengths and smallest angles in c->n0, c->l0, c->a0 */
static double geometry(Ctx *c, i64 u, i64 w, i64 x, i64 m, double absorbed) {
    const double *v = c->v, *pw = v + 3 * w, *pu0 = c->origin + 3 * u;
    double old_cot = c->min_cot, new_cot = 0.0, near = INFINITY;
    for (i64 i = 0; i < m; i++)
        if (c->a0[i] > old_cot) old_cot = c->a0[i];
    /* the checks first: no flipped or degenerate face, no worse sliver (the cap is checked before) */
    for (i64 i = 0; i < m; i++) {
        const i64 *t = c->faces + 3 * c->fan[i];
        if (t[0] == w || t[1] == w || t[2] == w) continue;
        const double *p[3];
        for (int j = 0; j < 3; j++) p[j] = v + 3 * (t[j] == u ? w : t[j]);
        double n1[3];
        cross3(p[1], p[2], p[0], n1);
        double l1 = sqrt(dot3(n1, n1)), l0 = c->l0[i];
        double lim = l0 * l1 > c->tiny ? l0 * l1 : c->tiny;
        int turned = dot3(c->n0 + 3 * i, n1) < c->cos_turn * lim;
        if (l1 <= c->tiny || (turned && l0 > c->tiny)) return INFINITY;
        double k = corner_max_cot(p[0], p[1], p[2], l1);
        if (k > new_cot) new_cot = k;
    }
    if (new_cot > old_cot) return INFINITY;
    /* the removed vertex's input position against its new fan */
    for (i64 i = 0; i < m; i++) {
        const i64 *t = c->faces + 3 * c->fan[i];
        if (t[0] == w || t[1] == w || t[2] == w) continue;
        const double *p[3];
        for (int j = 0; j < 3; j++) p[j] = v + 3 * (t[j] == u ? w : t[j]);
        double dist = point_triangle(pu0, p[0], p[1], p[2]);
        if (dist < near) near = dist;
    }
    if (near + absorbed <= c->tol) {
        /* the new faces' centroids against the old fan (the bound both ways) */
        double limit = c->tol - absorbed;
        for (i64 i = 0; i < m; i++) {
            const i64 *t = c->faces + 3 * c->fan[i];
            if (t[0] == w || t[1] == w || t[2] == w) continue;
            const double *n0 = c->n0 + 3 * i, *q0 = v + 3 * t[0];
            double off[3] = {pw[0] - q0[0], pw[1] - q0[1], pw[2] - q0[2]};
            if (!(fabs(dot3(off, n0)) > 1e-12 * c->size * sqrt(dot3(n0, n0)))) continue;
            double s[3];
            for (int j = 0; j < 3; j++) {
                double a0 = v[3 * (t[0] == u ? w : t[0]) + j], a1 = v[3 * (t[1] == u ? w : t[1]) + j];
                double a2 = v[3 * (t[2] == u ? w : t[2]) + j];
                s[j] = (a0 + a1 + a2) / 3.0;
            }
            double d = point_triangle(s, v + 3 * t[0], v + 3 * t[1], v + 3 * t[2]);
            if (d > limit) {
                for (i64 g = 0; g < m; g++) {
                    const i64 *o = c->faces + 3 * c->fan[g];
                    double e = point_triangle(s, v + 3 * o[0], v + 3 * o[1], v + 3 * o[2]);
                    if (g == 0 || e < d) d = e;
                }
            }
            if (d > near) near = d;
        }
    }
    if (x >= 0) {
        double e = segment(pu0, pw, v + 3 * x);
        if (e > near) near = e;
    }
    return near;
}

/* u's cheapest allowed collapse: its cost (INFINITY: none; NAN: out of memory) and target in *best_w */
static double evaluate(Ctx *c, i64 u, i64 *best_w, i64 restrict_to) {
    *best_w = -1;
    if (!c->removable[u] || c->frozen[u]) return INFINITY;
    if (c->deg[u] > c->max_fan) return INFINITY;
    i64 m = gather(c, u, 0);
    if (m <= 0) return INFINITY;
    if (grow(c, m, 2 * m + 2)) return NAN;
    i64 k = neighbours(c, u, c->fan, m, 0);
    int open = 0, bad = 0;
    i64 x_sum = 0;
    for (i64 i = 0; i < k; i++) {
        if (c->cnt[i] == 1) {
            open++;
            x_sum += c->nb[i];
        }
        if (c->cnt[i] > 2) bad = 1;
    }
    if (bad || !((open == 0 && m == k) || (open == 2 && m == k - 1))) return INFINITY;
    int border = open > 0;
    if (!border && m == 3) return INFINITY;
    double fan_err = 0.0;
    int flat = c->member[3 * u] >= 0, measured = 0;
    double best = INFINITY, best_len = 0.0, best_cost = INFINITY;
    i64 best_rank = 0;
    int same_fan = c->refused_at[u] == c->fan_version[u];
    uint64_t refused = same_fan ? c->refused[u] : 0;
    /* use_cache 0 (tests): the same collapses without the cache */
    double *known = c->use_cache && c->slot_of[u] >= 0 ? c->near + SLOTS * c->slot_of[u] : NULL;
    i64 *known_w = known ? c->near_w + SLOTS * c->slot_of[u] : NULL;
    if (known && !same_fan)
        for (int j = 0; j < SLOTS; j++) known_w[j] = -1;
    for (i64 i = 0; i < k; i++) {
        i64 w = c->nb[i];
        if (c->frozen[w] || (restrict_to > 0 && c->in_fan[w] != c->tick)) continue;
        if (border && c->cnt[i] != 1) continue;
        if (i < 64 && (refused >> i & 1)) continue;
        /* a collapse allowed before, with u's fan as it is now: its cap and geometry hold still, and its
         * topology too while w's fan is as it was */
        int cached = known && i < SLOTS && known_w[i] >= 0;
        if (!cached) {
            if (!subset(c->member + 3 * u, c->member + 3 * w)) continue;
            /* the new edges at w go to u's other neighbours (each lies on a face that stays): none over the cap */
            const double *pw = c->v + 3 * w;
            double longest2 = 0.0;
            for (i64 j = 0; j < k; j++) {
                if (j == i) continue;
                const double *px = c->v + 3 * c->nb[j];
                double d[3] = {px[0] - pw[0], px[1] - pw[1], px[2] - pw[2]};
                double d2 = dot3(d, d);
                if (d2 > longest2) longest2 = d2;
            }
            if (sqrt(longest2) > c->cap[u]) continue;
        }
        if (!cached || known_w[i] != c->fan_version[w]) {
            if (c->deg[w] > c->max_fan) continue;
            i64 mw = gather(c, w, 1);
            if (mw < 0) return NAN;
            if (grow(c, 0, 2 * mw + 2)) return NAN;
            i64 kw = neighbours(c, w, c->fan2, mw, 1);
            int w_bad = 0, w_open = 0;
            for (i64 q = 0; q < kw; q++) {
                if (c->cnt2[q] > 2) w_bad = 1;
                if (c->cnt2[q] == 1) w_open = 1;
            }
            if (w_bad) continue;
            if (!border && w_open && c->cnt[i] != 2) continue;
            /* link condition: u and w share exactly the neighbours opposite their common edge */
            int common = 0;
            for (i64 j = 0; j < k; j++)
                if (j != i && c->mark[1][c->nb[j]] == c->token[1]) common++;
            if (common != c->cnt[i]) continue;
        }
        if (!measured) {
            /* the fan's normals, lengths, smallest angles and absorbed error, once u has a candidate */
            measured = 1;
            for (i64 j = 0; j < m; j++) {
                const i64 *t = c->faces + 3 * c->fan[j];
                const double *p0 = c->v + 3 * t[0], *p1 = c->v + 3 * t[1], *p2 = c->v + 3 * t[2];
                double *n0 = c->n0 + 3 * j;
                cross3(p1, p2, p0, n0);
                c->l0[j] = sqrt(dot3(n0, n0));
                c->a0[j] = corner_max_cot(p0, p1, p2, c->l0[j]);
                for (int q = 0; q < 3; q++)
                    if (c->err[t[q]] > fan_err) fan_err = c->err[t[q]];
                if (flat && !face_on_plane(c, t)) flat = 0;
            }
        }
        i64 x = border ? x_sum - w : -1;
        double absorbed = (flat && x < 0) ? 0.0 : fan_err;
        if (!(absorbed <= c->tol)) continue;
        /* a bound known from before holds as it was while no part of it passes tol - absorbed, past which
         * geometry() refines it (the absorbed error may have grown since) */
        double kept = cached ? known[i] : NAN;
        int near_known = kept + absorbed <= c->tol && kept <= c->tol - absorbed;
        double near = near_known ? known[i] : geometry(c, u, w, x, m, absorbed);
        double cost = absorbed + near;
        if (!(cost <= c->tol)) {
            /* refused for as long as u's fan stays: the geometry is the same, and the absorbed error only
             * grows (a bound cut short because it passed the tolerance only ends the same way) */
            if (i < 64) refused |= (uint64_t)1 << i;
            if (cached) known_w[i] = -1;
            continue;
        }
        if (known && i < SLOTS) {
            known[i] = near;
            known_w[i] = c->fan_version[w];
        }
        /* cheapest; ties: the shorter edge, then the target's rank (both rounded: rotation-stable) */
        const double *pw = c->v + 3 * w;
        double q = nearbyint(cost / c->unit);
        double len = nearbyint(dist_to(c->v + 3 * u, pw) / c->unit);
        if (q < best || (q == best && (len < best_len || (len == best_len && c->rank[w] < best_rank)))) {
            best = q;
            best_cost = cost;
            best_len = len;
            best_rank = c->rank[w];
            *best_w = w;
        }
    }
    c->refused[u] = refused;
    c->refused_at[u] = c->fan_version[u];
    return best_cost;
}

/* add y to the touched vertices of this collapse, once */
static int touch(Ctx *c, i64 y) {
    if (c->stamp[y] == c->tick) return 0;
    c->stamp[y] = c->tick;
    if (c->n_touched >= c->cap_touched) {
        c->cap_touched = c->cap_touched ? 2 * c->cap_touched : 256;
        RESIZE(c->touched, c->cap_touched);
    }
    c->touched[c->n_touched++] = y;
    return 0;
}

/* queue u's evaluated collapse (q into w; NAN: out of memory); with restrict_to > 0 (only its candidates
 * into the first restrict_to touched vertices were evaluated) kept where cheaper than the one u has */
static int commit(Ctx *c, Heap *h, i64 u, i64 restrict_to, double q, i64 w) {
    if (q != q) return -1;
    if (restrict_to > 0) {
        if (w < 0 || (c->target[u] >= 0 && !(q < c->cost[u]))) return 0;
    } else {
        c->dirty[u] = 0;
    }
    c->version[u]++;
    c->target[u] = w;
    c->cost[u] = q;
    if (w < 0) return 0;
    Entry e = {nearbyint(q / c->unit), c->rank[u], u, c->version[u]};
    return heap_push(h, e);
}

static int push(Ctx *c, Heap *h, i64 u, i64 restrict_to) {
    i64 w;
    double q = evaluate(c, u, &w, restrict_to);
    return commit(c, h, u, restrict_to, q, w);
}

/* The evaluations of a batch (the vertices around one collapse, or a block of the first pass) share no
 * state but what they read: with threads > 1 they run in helper threads that spin between batches, each
 * with its own scratch (a copy of the context); the results are queued in batch order after, so the
 * collapses do not depend on the thread count. */
typedef struct Helper Helper;

typedef struct {
    int n;          /* threads, the calling one included */
    Ctx *ctx;       /* one per helper */
    Helper *helpers;
    pthread_t *tid;
    i64 gen, next, done, stop, tick;
    const i64 *items, *modes;
    i64 n_items, chunk;
    double *q;
    i64 *w;
} Pool;

struct Helper {
    Pool *pool;
    Ctx *ctx;
};

static void run_items(Pool *p, Ctx *c) {
    for (;;) {
        i64 i = __atomic_fetch_add(&p->next, p->chunk, __ATOMIC_RELAXED);
        if (i >= p->n_items) return;
        i64 end = i + p->chunk < p->n_items ? i + p->chunk : p->n_items;
        for (; i < end; i++) p->q[i] = evaluate(c, p->items[i], &p->w[i], p->modes[i]);
    }
}

static void *helper_main(void *arg) {
    Helper *hp = arg;
    Pool *p = hp->pool;
    i64 seen = 0;
    for (;;) {
        int spins = 0;
        i64 g;
        while ((g = __atomic_load_n(&p->gen, __ATOMIC_ACQUIRE)) == seen)
            if (++spins > 2048) sched_yield();
        seen = g;
        if (__atomic_load_n(&p->stop, __ATOMIC_ACQUIRE)) return NULL;
        hp->ctx->tick = p->tick;
        run_items(p, hp->ctx);
        __atomic_fetch_add(&p->done, 1, __ATOMIC_RELEASE);
    }
}

/* evaluate items[0..n) (restrict_to: modes) into q, w: in the pool's threads where it has them and the batch
 * is worth handing out */
static void evaluate_batch(Pool *p, Ctx *c, const i64 *items, const i64 *modes, i64 n, double *q, i64 *w) {
    if (p->n <= 1 || n < 8) {
        for (i64 i = 0; i < n; i++) q[i] = evaluate(c, items[i], &w[i], modes[i]);
        return;
    }
    p->items = items;
    p->modes = modes;
    p->n_items = n;
    p->q = q;
    p->w = w;
    p->chunk = n >= 4096 ? 64 : 2;
    p->tick = c->tick;
    __atomic_store_n(&p->next, 0, __ATOMIC_RELAXED);
    __atomic_store_n(&p->done, 0, __ATOMIC_RELAXED);
    __atomic_fetch_add(&p->gen, 1, __ATOMIC_RELEASE);
    run_items(p, c);
    for (int spins = 0; __atomic_load_n(&p->done, __ATOMIC_ACQUIRE) < p->n - 1;)
        if (++spins > 2048) sched_yield();
}

static void free_scratch(Ctx *c) {
    for (int j = 0; j < 2; j++) {
        free(c->mark[j]);
        free(c->slot[j]);
    }
    free(c->fan);
    free(c->fan2);
    free(c->nb);
    free(c->nb2);
    free(c->cnt);
    free(c->cnt2);
    free(c->n0);
    free(c->l0);
    free(c->a0);
}

/* a pool of threads - 1 helpers with their own scratch over c's shared state; p->n is 1 where none started */
static void pool_start(Pool *p, Ctx *c, i64 n, int threads) {
    memset(p, 0, sizeof *p);
    p->n = 1;
    if (threads <= 1) return;
    Helper *hp = p->helpers = calloc((size_t)threads, sizeof(Helper));
    p->ctx = calloc((size_t)threads, sizeof(Ctx));
    p->tid = calloc((size_t)threads, sizeof(pthread_t));
    if (!hp || !p->ctx || !p->tid) return;
    size_t nn = (size_t)(n > 0 ? n : 1);
    for (int t = 1; t < threads; t++) {
        Ctx *x = &p->ctx[t];
        *x = *c;
        x->fan = x->fan2 = x->nb = x->nb2 = NULL;
        x->cnt = x->cnt2 = NULL;
        x->n0 = x->l0 = x->a0 = NULL;
        x->cap_fan = x->cap_nb = 0;
        x->token[0] = x->token[1] = 0;
        int ok = 1;
        for (int j = 0; j < 2; j++) {
            x->mark[j] = calloc(nn, sizeof(i64));
            x->slot[j] = malloc(nn * sizeof(int));
            ok = ok && x->mark[j] && x->slot[j];
        }
        if (!ok || grow(x, 64, 64)) {
            free_scratch(x);
            break;
        }
        hp[t].pool = p;
        hp[t].ctx = x;
        if (pthread_create(&p->tid[t], NULL, helper_main, &hp[t]) != 0) {
            free_scratch(x);
            break;
        }
        p->n = t + 1;
    }
}

static void pool_stop(Pool *p) {
    if (p->n > 1) {
        __atomic_store_n(&p->stop, 1, __ATOMIC_RELEASE);
        __atomic_fetch_add(&p->gen, 1, __ATOMIC_RELEASE);
        for (int t = 1; t < p->n; t++) {
            pthread_join(p->tid[t], NULL);
            free_scratch(&p->ctx[t]);
        }
    }
    free(p->helpers);
    free(p->ctx);
    free(p->tid);
}

/* room for a batch of count evaluations */
static int batch_room(i64 count, i64 *room, i64 **items, i64 **modes, double **q, i64 **w) {
    if (count <= *room) return 0;
    i64 k = 2 * count;
    RESIZE(*items, k);
    RESIZE(*modes, k);
    RESIZE(*q, k);
    RESIZE(*w, k);
    *room = k;
    return 0;
}

/* Returns the number of collapses made, -1 when out of memory.  Arrays are changed in place: faces (nf, 3),
 * alive (nf), source (nf, -1 for changed faces), removable (n), err (n).  threads > 1: the evaluations run in
 * that many threads (the same collapses). */
/* Whether collapsing u into w (u's fan in c->fan[0..m)) would make a new face pass through another face
 * (planemesh.intersections' rules, exact): the new faces against each other and against every live face whose
 * box meets theirs (the grid).  The collapses keep normals and slivers in bounds, but a fan folded over a
 * neighbouring sheet (a thin wall, a kept bump) or a new face crossing a crease needs the full test. */
static int collapse_crosses(Ctx *c, i64 u, i64 w, i64 m) {
    const i64 *faces = c->faces;
    i64 made[3 * 64];
    i64 k = 0;
    if (m > 64) return 1; /* a fan that large goes untested: refused */
    for (i64 i = 0; i < m; i++) {
        const i64 *t = faces + 3 * c->fan[i];
        c->face_tick[c->fan[i]] = c->tick;
        if (t[0] == w || t[1] == w || t[2] == w) continue;
        for (int j = 0; j < 3; j++) made[3 * k + j] = t[j] == u ? w : t[j];
        k++;
    }
    int ax[64];
    for (i64 a = 0; a < k; a++) ax[a] = face_axis(c->v, made + 3 * a);
    for (i64 a = 0; a < k; a++)
        for (i64 b = a + 1; b < k; b++)
            if (faces_cross(c->v, made + 3 * a, made + 3 * b, ax[a], ax[b])) return 1;
    for (i64 a = 0; a < k; a++) {
        double lo[3], hi[3];
        i64 c0[3], c1[3];
        face_box(c->v, made + 3 * a, lo, hi);
        cell_range(&c->grid, lo, hi, c0, c1);
        for (i64 x = c0[0]; x <= c1[0]; x++)
            for (i64 y = c0[1]; y <= c1[1]; y++)
                for (i64 z = c0[2]; z <= c1[2]; z++) {
                    const Cell *cell = grid_cell(&c->grid, (x * c->grid.side + y) * c->grid.side + z, 0);
                    for (i64 q = 0; cell && q < cell->n; q++) {
                        i64 g = cell->ids[q];
                        if (!c->alive[g] || c->face_tick[g] == c->tick) continue;
                        if (c->face_axis[g] == -2) c->face_axis[g] = (int8_t)face_axis(c->v, faces + 3 * g);
                        if (faces_cross(c->v, made + 3 * a, faces + 3 * g, ax[a], c->face_axis[g])) return 1;
                    }
                }
    }
    return 0;
}

i64 concise_collapse(i64 n, i64 nf, const double *v, const double *origin, const double *cap, const i64 *member,
                     const i64 *rank, const uint8_t *frozen, i64 *faces, i64 *source, uint8_t *alive,
                     uint8_t *removable, double *err, double tol, double max_turn_deg, double min_angle_deg,
                     double size, i64 max_fan, i64 threads, i64 use_cache) {
    Ctx c;
    memset(&c, 0, sizeof c);
    c.v = v;
    c.origin = origin;
    c.cap = cap;
    c.member = member;
    c.rank = rank;
    c.frozen = frozen;
    c.faces = faces;
    c.alive = alive;
    c.removable = removable;
    c.err = err;
    c.tol = tol;
    c.cos_turn = cos(max_turn_deg * PI / 180.0);
    c.min_cot = 1.0 / tan(min_angle_deg * PI / 180.0);
    c.size = size;
    c.max_fan = max_fan;
    c.use_cache = use_cache != 0;
    c.tiny = 1e-14 * size * size;
    c.unit = 1e-9 * size;
    i64 made = -1;
    Heap h = {0, 0, 0};
    Pool pool;
    memset(&pool, 0, sizeof pool);
    pool.n = 1;
    i64 room = 0, *items = NULL, *modes = NULL, *bw = NULL;
    double *bq = NULL;
    size_t nn = (size_t)(n > 0 ? n : 1);
    c.cost = malloc(nn * sizeof(double));
    c.target = malloc(nn * sizeof(i64));
    c.head = malloc(nn * sizeof(i64));
    c.next = malloc((size_t)(nf > 0 ? 3 * nf : 1) * sizeof(i64));
    c.stamp = calloc(nn, sizeof(i64));
    c.in_fan = calloc(nn, sizeof(i64));
    c.version = calloc(nn, sizeof(i64));
    c.deg = calloc(nn, sizeof(i64));
    c.dirty = calloc(nn, 1);
    c.refused = calloc(nn, sizeof(uint64_t));
    c.refused_at = malloc(nn * sizeof(i64));
    c.fan_version = calloc(nn, sizeof(i64));
    c.slot_of = malloc(nn * sizeof(i64));
    c.face_tick = calloc((size_t)(nf > 0 ? nf : 1), sizeof(i64));
    c.face_axis = malloc((size_t)(nf > 0 ? nf : 1));
    if (c.face_axis) memset(c.face_axis, 0xfe, (size_t)(nf > 0 ? nf : 1)); /* -2 */
    for (int j = 0; j < 2; j++) {
        c.mark[j] = calloc(nn, sizeof(i64));
        c.slot[j] = malloc(nn * sizeof(int));
        if (!c.mark[j] || !c.slot[j]) goto done;
    }
    if (!c.cost || !c.target || !c.head || !c.next || !c.stamp || !c.in_fan || !c.version || !c.deg || !c.dirty ||
        !c.refused || !c.refused_at || !c.fan_version || !c.slot_of || !c.face_tick || !c.face_axis || grow(&c, 64, 64))
        goto done;
    i64 rows = 0;
    for (i64 i = 0; i < n; i++) c.slot_of[i] = removable[i] && !frozen[i] ? rows++ : -1;
    c.near = malloc((size_t)(rows > 0 ? rows : 1) * SLOTS * sizeof(double));
    c.near_w = malloc((size_t)(rows > 0 ? rows : 1) * SLOTS * sizeof(i64));
    if (!c.near || !c.near_w) goto done;
    memset(c.near_w, 0xff, (size_t)(rows > 0 ? rows : 1) * SLOTS * sizeof(i64));
    for (i64 i = 0; i < n; i++) {
        c.head[i] = -1;
        c.refused_at[i] = -1;
    }
    for (i64 k = 3 * nf - 1; k >= 0; k--) {
        if (!alive[k / 3]) continue;
        i64 y = faces[k];
        c.deg[y]++;
        c.next[k] = c.head[y];
        c.head[y] = k;
    }
    if (grid_start(&c.grid, v, faces, alive, nf)) goto done;
    for (i64 u = 0; u < n; u++) {
        c.cost[u] = INFINITY;
        c.target[u] = -1;
    }
    pool_start(&pool, &c, n, (int)(threads < 64 ? threads : 64));
    /* the first evaluation of every removable vertex, in blocks */
    for (i64 u0 = 0; u0 < n; u0 += 8192) {
        i64 nb = 0, end = u0 + 8192 < n ? u0 + 8192 : n;
        if (batch_room(end - u0, &room, &items, &modes, &bq, &bw)) goto oom;
        for (i64 u = u0; u < end; u++)
            if (removable[u] && !frozen[u]) {
                items[nb] = u;
                modes[nb++] = 0;
            }
        evaluate_batch(&pool, &c, items, modes, nb, bq, bw);
        for (i64 i = 0; i < nb; i++)
            if (commit(&c, &h, items[i], 0, bq[i], bw[i])) goto oom;
    }
    made = 0;
    while (h.size) {
        Entry e = heap_pop(&h);
        i64 u = e.u;
        if (e.ver != c.version[u] || !removable[u] || c.target[u] < 0) continue;
        if (c.dirty[u]) { /* its neighbourhood changed since: evaluate it again before taking it */
            if (push(&c, &h, u, 0)) goto oom;
            continue;
        }
        i64 w = c.target[u], nc, nt;
        double cu = c.cost[u];
        i64 m = gather(&c, u, 0);
        if (m < 0) goto oom;
        c.tick++;
        if (collapse_crosses(&c, u, w, m)) { /* refused; evaluated again when its neighbourhood changes */
            c.target[u] = -1;
            continue;
        }
        /* the vertices of u's fan (their faces change) absorb the collapse's error */
        c.tick++;
        c.n_touched = 0;
        for (i64 i = 0; i < m; i++) {
            const i64 *t = faces + 3 * c.fan[i];
            for (int j = 0; j < 3; j++) {
                if (err[t[j]] < cu) err[t[j]] = cu;
                if (touch(&c, t[j])) goto oom;
            }
        }
        nc = c.n_touched;
        for (i64 i = 0; i < nc; i++) {
            c.in_fan[c.touched[i]] = c.tick;
            c.fan_version[c.touched[i]]++;
        }
        for (i64 i = 0; i < m; i++) {
            i64 f = c.fan[i], *t = faces + 3 * f;
            source[f] = -1;
            if (t[0] == w || t[1] == w || t[2] == w) {
                alive[f] = 0;
                for (int j = 0; j < 3; j++) c.deg[t[j]]--;
                continue;
            }
            for (int j = 0; j < 3; j++)
                if (t[j] == u) t[j] = w;
            c.deg[w]++;
            c.face_axis[f] = -2;
            if (grid_add(&c.grid, v, t, f)) goto oom;
        }
        /* u's corners go to w's list (the dead ones are pruned below) */
        if (c.head[u] >= 0) {
            i64 k = c.head[u];
            while (c.next[k] >= 0) k = c.next[k];
            c.next[k] = c.head[w];
            c.head[w] = c.head[u];
            c.head[u] = -1;
        }
        removable[u] = 0;
        c.deg[u] = 0;
        c.version[u]++;
        made++;
        /* the ring around them: their candidates into the fan's vertices may change */
        for (i64 i = 0; i < nc; i++) {
            i64 y = c.touched[i];
            if (y == u || c.deg[y] > c.max_fan) continue; /* a hub's neighbours keep their fans (see max_fan) */
            prune(&c, y);
            i64 my = gather(&c, y, 1);
            if (my < 0) goto oom;
            for (i64 g = 0; g < my; g++)
                for (int j = 0; j < 3; j++)
                    if (touch(&c, faces[3 * c.fan2[g] + j])) goto oom;
        }
        nt = c.n_touched;
        if (batch_room(nt, &room, &items, &modes, &bq, &bw)) goto oom;
        i64 nb = 0;
        for (i64 i = 0; i < nt; i++) {
            i64 y = c.touched[i];
            if (y == u || !removable[y] || frozen[y]) continue;
            /* outside the fan: the geometry of y's other candidates is as it was, only the error they
             * absorbed may have grown (their cost can only rise), so only the candidates into the fan are
             * evaluated now; a vertex with a candidate before is evaluated in full when it comes up */
            if (i >= nc && c.target[y] >= 0) c.dirty[y] = 1;
            items[nb] = y;
            modes[nb++] = i < nc ? 0 : nc;
        }
        evaluate_batch(&pool, &c, items, modes, nb, bq, bw);
        for (i64 i = 0; i < nb; i++)
            if (commit(&c, &h, items[i], modes[i], bq[i], bw[i])) goto oom;
    }
    goto done;
oom:
    made = -1;
done:
    pool_stop(&pool);
    free(items);
    free(modes);
    free(bq);
    free(bw);
    free(h.a);
    free(c.cost);
    free(c.target);
    free(c.head);
    free(c.next);
    free(c.stamp);
    free(c.in_fan);
    free(c.version);
    free(c.deg);
    free(c.dirty);
    free(c.refused);
    free(c.refused_at);
    free(c.fan_version);
    free(c.slot_of);
    free(c.face_tick);
    free(c.face_axis);
    grid_free(&c.grid);
    free(c.near);
    free(c.near_w);
    for (int j = 0; j < 2; j++) {
        free(c.mark[j]);
        free(c.slot[j]);
    }
    free(c.touched);
    free(c.fan);
    free(c.fan2);
    free(c.nb);
    free(c.nb2);
    free(c.cnt);
    free(c.cnt2);
    free(c.n0);
    free(c.l0);
    free(c.a0);
    return made;
}
