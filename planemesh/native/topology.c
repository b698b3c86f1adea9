/* The edges of a triangle mesh and its vertex adjacency (planemesh.topology.build_topology), without a sort
 * of all half-edges.
 *
 * A half-edge's undirected edge is (lo, hi), its two vertices in order.  The half-edges are bucketed by lo
 * (a counting sort, linear), each bucket is sorted by hi (a few entries: insertion sort; a hub's many: a
 * merge sort), and the distinct (lo, hi) pairs numbered in that order are exactly np.unique of the keys
 * lo * N + hi that the numpy path sorts.  The adjacency's rows come out sorted too: row v holds first its
 * neighbours below v (edges (a, v), met in order of a) and then those above (edges (v, b), in order of b).
 *
 * Plain C99, no Python headers: compiled into planemesh.native._kernels at install time (kernels.h).
 */
#include <math.h>
#include <stdint.h>

#include "kernels.h"
#include <stdlib.h>
#include <string.h>

typedef int64_t i64;

/* sort idx[0..m) by key[idx] (ties by idx: a stable order), with tmp[0..m) as scratch */
static void sort_bucket(i64 *idx, i64 m, const i64 *key, i64 *tmp) {
    if (m < 32) {
        for (i64 i = 1; i < m; i++) {
            i64 x = idx[i], kx = key[x], j = i - 1;
            while (j >= 0 && (key[idx[j]] > kx || (key[idx[j]] == kx && idx[j] > x))) {
                idx[j + 1] = idx[j];
                j--;
            }
            idx[j + 1] = x;
        }
        return;
    }
    i64 h = m / 2;
    sort_bucket(idx, h, key, tmp);
    sort_bucket(idx + h, m - h, key, tmp);
    i64 a = 0, b = h, k = 0;
    while (a < h && b < m) {
        i64 x = idx[a], y = idx[b];
        if (key[y] < key[x] || (key[y] == key[x] && y < x))
            tmp[k++] = idx[b++];
        else
            tmp[k++] = idx[a++];
    }
    while (a < h) tmp[k++] = idx[a++];
    while (b < m) tmp[k++] = idx[b++];
    memcpy(idx, tmp, (size_t)m * sizeof *idx);
}

/* Edges of the nf faces (nf, 3) over n vertices: face_edges (3 nf: the edge id of the half-edges (f0,f1),
 * (f1,f2), (f2,f0) of each face), edges (2 per edge, lo < hi or lo == hi for a degenerate face's, sorted)
 * and edge_face_count (per edge), all of room 3 nf.  Returns the number of edges, -1 when out of memory,
 * -2 when a vertex index lies outside 0..n-1. */
i64 mesh_edges(i64 n, i64 nf, const i64 *faces, i64 *face_edges, i64 *edges, i64 *edge_face_count) {
    i64 m = 3 * nf;
    for (i64 k = 0; k < m; k++)
        if (faces[k] < 0 || faces[k] >= n) return -2;
    i64 *start = calloc((size_t)n + 1, sizeof(i64));
    i64 *hi = malloc((size_t)(m > 0 ? m : 1) * sizeof(i64));
    i64 *order = malloc((size_t)(m > 0 ? m : 1) * sizeof(i64));
    i64 *tmp = malloc((size_t)(m > 0 ? m : 1) * sizeof(i64));
    i64 count = -1;
    if (!start || !hi || !order || !tmp) goto done;
    for (i64 f = 0; f < nf; f++) {
        const i64 *t = faces + 3 * f;
        for (int j = 0; j < 3; j++) {
            i64 a = t[j], b = t[j == 2 ? 0 : j + 1];
            i64 lo = a < b ? a : b;
            hi[3 * f + j] = a < b ? b : a;
            start[lo + 1]++;
        }
    }
    for (i64 v = 0; v < n; v++) start[v + 1] += start[v];
    /* order: half-edges by lo, in half-edge order within a bucket (start[v] is advanced, then restored) */
    for (i64 k = 0; k < m; k++) {
        const i64 *t = faces + 3 * (k / 3);
        int j = (int)(k % 3);
        i64 a = t[j], b = t[j == 2 ? 0 : j + 1];
        order[start[a < b ? a : b]++] = k;
    }
    for (i64 v = n; v > 0; v--) start[v] = start[v - 1];
    start[0] = 0;
    count = 0;
    for (i64 v = 0; v < n; v++) {
        i64 s = start[v], e = start[v + 1];
        if (e - s > 1) sort_bucket(order + s, e - s, hi, tmp);
        i64 last = -1;
        for (i64 i = s; i < e; i++) {
            i64 k = order[i];
            if (hi[k] != last) {
                last = hi[k];
                edges[2 * count] = v;
                edges[2 * count + 1] = last;
                edge_face_count[count] = 0;
                count++;
            }
            face_edges[k] = count - 1;
            edge_face_count[count - 1]++;
        }
    }
done:
    free(start);
    free(hi);
    free(order);
    free(tmp);
    return count;
}

/* The symmetric vertex adjacency of the ne sorted edges (2 ne, as mesh_edges gives them; an edge lo == hi
 * is left out) as CSR: indptr (n + 1) and indices (room 2 ne), each row sorted.  Returns the number of
 * entries, -1 when out of memory. */
i64 edge_adjacency(i64 n, i64 ne, const i64 *edges, i64 *indptr, i64 *indices) {
    i64 *fill = calloc((size_t)n + 1, sizeof(i64));
    if (!fill) return -1;
    memset(indptr, 0, ((size_t)n + 1) * sizeof(i64));
    for (i64 e = 0; e < ne; e++) {
        i64 a = edges[2 * e], b = edges[2 * e + 1];
        if (a == b) continue;
        indptr[a + 1]++;
        indptr[b + 1]++;
    }
    for (i64 v = 0; v < n; v++) indptr[v + 1] += indptr[v];
    /* the neighbours below each vertex first (edges come in order of lo), then those above */
    for (i64 e = 0; e < ne; e++) {
        i64 a = edges[2 * e], b = edges[2 * e + 1];
        if (a != b) indices[indptr[b] + fill[b]++] = a;
    }
    for (i64 e = 0; e < ne; e++) {
        i64 a = edges[2 * e], b = edges[2 * e + 1];
        if (a != b) indices[indptr[a] + fill[a]++] = b;
    }
    free(fill);
    return indptr[n];
}

static int cmp_i64(const void *a, const void *b) {
    i64 x = *(const i64 *)a, y = *(const i64 *)b;
    return (x > y) - (x < y);
}

/* Zeroed arrays over a mesh's edges (2 bytes each) and vertices (an int32 each), kept by each thread from
 * call to call and given back zeroed by the caller (a patch touches a few pages of them: allocating them
 * afresh each time would fault every page in again).  Returns 0, -1 when out of memory. */
static __thread uint8_t *scratch_edges;
static __thread int32_t *scratch_vertices;
static __thread i64 scratch_ne, scratch_nv;

static int scratch(i64 n_edges, i64 n_vertices, uint8_t **edges, int32_t **vertices) {
    if (n_edges > scratch_ne || !scratch_edges) {
        free(scratch_edges);
        scratch_ne = n_edges > 0 ? n_edges : 1;
        scratch_edges = calloc((size_t)scratch_ne, 2);
    }
    if (n_vertices > scratch_nv || !scratch_vertices) {
        free(scratch_vertices);
        scratch_nv = n_vertices > 0 ? n_vertices : 1;
        scratch_vertices = calloc((size_t)scratch_nv, sizeof(int32_t));
    }
    if (!scratch_edges || !scratch_vertices) {
        free(scratch_edges);
        free(scratch_vertices);
        scratch_edges = NULL;
        scratch_vertices = NULL;
        scratch_ne = scratch_nv = 0;
        return -1;
    }
    *edges = scratch_edges;
    *vertices = scratch_vertices;
    return 0;
}

/* The edges and vertices of a patch of k faces (k * 3 vertex ids in 0..n_vertices, edge ids fe in
 * 0..n_edges), counted in arrays over all the mesh's edges and vertices (scratch()).  Into bnd (room 2 * 3k): the start and end of each half-edge on an edge of no other patch
 * face, in half-edge order; into odd (room 2 * 3k): both ends of each half-edge on an edge of three or more
 * patch faces; into wrong (room 3k, sorted): the edges of two patch faces that both run them the same way
 * (neither or both from the smaller vertex to the larger); into verts (room 3k, sorted) the patch's vertices
 * and into in_patch their faces in the patch.  sizes: how many went into bnd (half-edges), odd (vertices),
 * wrong and verts.  Returns 0, -1 for an index out of range, -2 when out of memory. */
i64 patch_counts(i64 k, i64 n_edges, i64 n_vertices, const i64 *faces, const i64 *fe, i64 *bnd, i64 *odd,
                 i64 *wrong, i64 *verts, i64 *in_patch, i64 *sizes) {
    i64 n = 3 * k;
    for (i64 p = 0; p < n; p++)
        if (fe[p] < 0 || fe[p] >= n_edges || faces[p] < 0 || faces[p] >= n_vertices) return -1;
    uint8_t *count; /* per edge: faces, forward runs */
    int32_t *corners;
    if (scratch(n_edges, n_vertices, &count, &corners)) return -2;
    i64 nv = 0;
    for (i64 p = 0; p < n; p++) {
        uint8_t *c = count + 2 * fe[p];
        i64 a = faces[p], b = faces[p % 3 == 2 ? p - 2 : p + 1];
        if (c[0] < 255) c[0]++;
        if (a < b && c[1] < 255) c[1]++;
        if (corners[a]++ == 0) verts[nv++] = a;
    }
    i64 nb = 0, no = 0, m = 0;
    for (i64 p = 0; p < n; p++) {
        uint8_t *c = count + 2 * fe[p];
        i64 a = faces[p], b = faces[p % 3 == 2 ? p - 2 : p + 1];
        if (c[0] == 1) {
            bnd[2 * nb] = a;
            bnd[2 * nb + 1] = b;
            nb++;
        } else if (c[0] > 2) {
            odd[no++] = a;
            odd[no++] = b;
        } else if (c[1] != 1) {
            wrong[m++] = fe[p];
            c[1] = 1; /* listed once */
        }
    }
    qsort(wrong, (size_t)m, sizeof(i64), cmp_i64);
    i64 lo = n_vertices, hi = -1;
    for (i64 i = 0; i < nv; i++) {
        if (verts[i] < lo) lo = verts[i];
        if (verts[i] > hi) hi = verts[i];
    }
    if (hi - lo < 16 * nv) { /* a dense span: read the vertices off the counts in order */
        i64 j = 0;
        for (i64 x = lo; x <= hi; x++)
            if (corners[x]) verts[j++] = x;
    } else {
        qsort(verts, (size_t)nv, sizeof(i64), cmp_i64);
    }
    for (i64 i = 0; i < nv; i++) in_patch[i] = corners[verts[i]];
    sizes[0] = nb;
    sizes[1] = no;
    sizes[2] = m;
    sizes[3] = nv;
    for (i64 p = 0; p < n; p++) { /* the scratch back to zeros, where this patch wrote */
        count[2 * fe[p]] = count[2 * fe[p] + 1] = 0;
        corners[faces[p]] = 0;
    }
    return 0;
}

/* The manifold edges (edge_face_count 2) whose two faces run them the same way (neither or both from the
 * smaller vertex to the larger), of nf faces (nf * 3) with their edge ids (nf * 3, in 0..n_edges).  Returns
 * their number, -1 for an edge id out of range, -2 when out of memory. */
i64 orientation_conflicts(i64 nf, i64 n_edges, const i64 *faces, const i64 *face_edges, const i64 *edge_face_count) {
    i64 n = 3 * nf;
    for (i64 p = 0; p < n; p++)
        if (face_edges[p] < 0 || face_edges[p] >= n_edges) return -1;
    uint8_t *forward = calloc((size_t)(n_edges > 0 ? n_edges : 1), 1);
    if (!forward) return -2;
    for (i64 p = 0; p < n; p++)
        if (faces[p] < faces[p % 3 == 2 ? p - 2 : p + 1] && forward[face_edges[p]] < 255) forward[face_edges[p]]++;
    i64 count = 0;
    for (i64 e = 0; e < n_edges; e++) count += edge_face_count[e] == 2 && forward[e] != 1;
    free(forward);
    return count;
}

/* out (n, 3) = the sum of the (nf, 3) face normals fn over each vertex's faces, added in face order (as
 * np.bincount adds its weights).  Returns 0, -1 for a vertex id out of range. */
i64 vertex_normal_sums(i64 n, i64 nf, const i64 *faces, const double *fn, double *out) {
    for (i64 p = 0; p < 3 * nf; p++)
        if (faces[p] < 0 || faces[p] >= n) return -1;
    memset(out, 0, (size_t)n * 3 * sizeof(double));
    for (i64 f = 0; f < nf; f++)
        for (int j = 0; j < 3; j++) {
            double *o = out + 3 * faces[3 * f + j];
            o[0] += fn[3 * f];
            o[1] += fn[3 * f + 1];
            o[2] += fn[3 * f + 2];
        }
    return 0;
}

/* y (n, 3) = (A + I) x for the n x n adjacency A with unit entries given by its CSR rows (indptr, indices:
 * int32 as scipy keeps them, each row sorted): row i adds x over its neighbours and i itself in column order, as scipy's sparse product
 * with the canonical sum A + I does.  Returns 0, -1 where A holds a diagonal entry (not written for). */
i64 ring_sums(i64 n, const int32_t *indptr, const int32_t *indices, const double *x, double *y) {
    for (i64 i = 0; i < n; i++) {
        double s0 = 0.0, s1 = 0.0, s2 = 0.0;
        int self = 0;
        for (i64 q = indptr[i]; q < indptr[i + 1]; q++) {
            i64 j = indices[q];
            if (j == i) return -1;
            if (!self && j > i) {
                self = 1;
                s0 += x[3 * i];
                s1 += x[3 * i + 1];
                s2 += x[3 * i + 2];
            }
            s0 += x[3 * j];
            s1 += x[3 * j + 1];
            s2 += x[3 * j + 2];
        }
        if (!self) {
            s0 += x[3 * i];
            s1 += x[3 * i + 1];
            s2 += x[3 * i + 2];
        }
        y[3 * i] = s0;
        y[3 * i + 1] = s1;
        y[3 * i + 2] = s2;
    }
    return 0;
}

/* Whether a face's three vertex ids t[0..2] are not all in 0..n-1. */
static inline int outside(const i64 *t, i64 n) {
    return (uint64_t)t[0] >= (uint64_t)n || (uint64_t)t[1] >= (uint64_t)n || (uint64_t)t[2] >= (uint64_t)n;
}

/* How many of a face's three vertices are set in mask. */
static inline int corners_in(const i64 *t, const uint8_t *mask) {
    return (mask[t[0]] != 0) + (mask[t[1]] != 0) + (mask[t[2]] != 0);
}

/* out (nf, 3): the area-weighted normals (v1 - v0) x (v2 - v0) of the nf faces (nf * 3 ids into the nv
 * vertices v), operation for operation as planemesh.topology.face_normals computes them.  Returns 0, -1 for
 * a vertex id out of range (out then partly written). */
i64 face_normal_rows(i64 nf, i64 nv, const double *v, const i64 *faces, double *out) {
    for (i64 f = 0; f < nf; f++) {
        const i64 *t = faces + 3 * f;
        if (outside(t, nv)) return -1;
        const double *p0 = v + 3 * t[0], *p1 = v + 3 * t[1], *p2 = v + 3 * t[2];
        double a0 = p1[0] - p0[0], a1 = p1[1] - p0[1], a2 = p1[2] - p0[2];
        double b0 = p2[0] - p0[0], b1 = p2[1] - p0[1], b2 = p2[2] - p0[2];
        double *o = out + 3 * f;
        o[0] = a1 * b2 - a2 * b1;
        o[1] = a2 * b0 - a0 * b2;
        o[2] = a0 * b1 - a1 * b0;
    }
    return 0;
}

/* out (nf): how many of each face's three vertices (nf * 3 ids into n) are set in mask (n bytes).  Returns
 * 0, -1 for a vertex id out of range. */
i64 corner_counts(i64 nf, i64 n, const i64 *faces, const uint8_t *mask, int8_t *out) {
    for (i64 f = 0; f < nf; f++) {
        const i64 *t = faces + 3 * f;
        if (outside(t, n)) return -1;
        out[f] = (int8_t)corners_in(t, mask);
    }
    return 0;
}

/* Douglas-Peucker on runs of loop vertices (planemesh.polyline.simplify_open_boundary): run r goes from loop
 * position lo[r] to hi[r] (hi may pass the loop's end and wrap) of the loop of n[r] vertices starting at
 * s0[r] of xy (B, 2); both ends are kept already.  A run is split at its farthest inner vertex (the first
 * among equals) while that lies beyond tolerance from the chord, which keep[] then marks; the distances
 * are the numpy path's, operation for operation.  Returns 0, -1 when out of memory. */
i64 douglas_peucker(i64 runs, const double *xy, const i64 *s0, const i64 *n, const i64 *lo, const i64 *hi,
                    double tolerance, uint8_t *keep) {
    i64 cap = 64, top = 0;
    i64 *stack = malloc((size_t)cap * 4 * sizeof(i64));
    if (!stack) return -1;
    for (i64 r = 0; r < runs; r++) {
        stack[4 * top] = s0[r];
        stack[4 * top + 1] = n[r];
        stack[4 * top + 2] = lo[r];
        stack[4 * top + 3] = hi[r];
        top++;
        while (top > 0) {
            top--;
            i64 s = stack[4 * top], m = stack[4 * top + 1], a = stack[4 * top + 2], b = stack[4 * top + 3];
            if (b - a < 2) continue;
            const double *p = xy + 2 * (s + a % m), *q = xy + 2 * (s + b % m);
            double dx = q[0] - p[0], dy = q[1] - p[1];
            double l2 = dx * dx + dy * dy, best = -1.0;
            i64 at = -1;
            for (i64 k = a + 1; k < b; k++) {
                const double *x = xy + 2 * (s + k % m);
                double rx = x[0] - p[0], ry = x[1] - p[1], t = 0.0;
                if (l2 > 0) {
                    t = (rx * dx + ry * dy) / l2;
                    t = t < 0.0 ? 0.0 : (t > 1.0 ? 1.0 : t);
                }
                double ex = rx - t * dx, ey = ry - t * dy;
                double d = sqrt(ex * ex + ey * ey);
                if (d > best) {
                    best = d;
                    at = k;
                }
            }
            if (!(best > tolerance)) continue;
            keep[s + at % m] = 1;
            if (top + 2 > cap) {
                cap *= 2;
                i64 *grown = realloc(stack, (size_t)cap * 4 * sizeof(i64));
                if (!grown) {
                    free(stack);
                    return -1;
                }
                stack = grown;
            }
            i64 *e = stack + 4 * top;
            e[0] = s, e[1] = m, e[2] = a, e[3] = at;
            e[4] = s, e[5] = m, e[6] = at, e[7] = b;
            top += 2;
        }
    }
    free(stack);
    return 0;
}

/* Into out (room nf): the faces f, in order, with !skip[f] and (at least at_least of their three vertices
 * in mask, or also[f]); skip and also may be NULL.  Returns how many, -1 for a vertex id out of range. */
i64 select_faces(i64 nf, i64 n, const i64 *faces, const uint8_t *mask, i64 at_least, const uint8_t *skip,
                 const uint8_t *also, i64 *out) {
    i64 m = 0;
    for (i64 f = 0; f < nf; f++) {
        const i64 *t = faces + 3 * f;
        if (outside(t, n)) return -1;
        if (skip && skip[f]) continue;
        if (corners_in(t, mask) >= at_least || (also && also[f])) out[m++] = f;
    }
    return m;
}
