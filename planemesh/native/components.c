/* Connected components of an undirected graph given as edge lists (planemesh.topology.edge_components),
 * and of faces through their shared edges (planemesh.topology.face_components).
 *
 * Union-find with path halving; a root is always the smallest node of its set (the larger root is hung
 * under the smaller), so numbering the roots in node order gives each component the label scipy's
 * connected_components gives it: components numbered by their smallest node.  No sparse matrix is
 * built: on a million-face mesh the coo -> csr conversion and scipy's validation cost more than the
 * search itself.
 *
 * Plain C99, no Python headers: compiled into planemesh.native._kernels at install time (kernels.h).
 */
#include <math.h>
#include <stdint.h>

#include "kernels.h"
#include <stdlib.h>
#include <string.h>

typedef int64_t i64;

static i64 find(i64 *parent, i64 x) {
    while (parent[x] != x) {
        parent[x] = parent[parent[x]];
        x = parent[x];
    }
    return x;
}

/* the roots of parent (n) numbered in node order into label (a root r <= i is numbered before i); returns
 * their number */
static i64 number_roots(i64 *parent, i64 n, i64 *label) {
    i64 count = 0;
    for (i64 i = 0; i < n; i++) {
        i64 r = find(parent, i);
        label[i] = r == i ? count++ : label[r];
    }
    return count;
}

static void join(i64 *parent, i64 x, i64 y) {
    i64 rx = find(parent, x), ry = find(parent, y);
    if (rx < ry)
        parent[ry] = rx;
    else if (ry < rx)
        parent[rx] = ry;
}

/* labels (n) of the components of the graph on n nodes with the m edges (a[i], b[i]); returns their
 * number, -1 when a node index is out of range, -2 when out of memory */
i64 edge_components(i64 n, i64 m, const i64 *a, const i64 *b, i64 *label) {
    for (i64 i = 0; i < m; i++)
        if (a[i] < 0 || a[i] >= n || b[i] < 0 || b[i] >= n) return -1;
    i64 *parent = malloc((size_t)(n > 0 ? n : 1) * sizeof(i64));
    if (!parent) return -2;
    for (i64 i = 0; i < n; i++) parent[i] = i;
    for (i64 i = 0; i < m; i++) join(parent, a[i], b[i]);
    i64 count = number_roots(parent, n, label);
    free(parent);
    return count;
}

/* labels (k) of the components of k faces whose edge ids (k * 3, in 0..n_edges) are fe: each edge joins the
 * faces that use it one after the other in face order (what face_adjacency_pairs pairs), where their
 * label (NULL: none) is the same.  The last face seen on each edge sits in an array over all edge ids
 * when that is small next to the faces, else in a hash table.  Returns the number of components, -1 for
 * an edge id out of range, -2 when out of memory. */
i64 face_components(i64 k, i64 n_edges, const i64 *fe, const i64 *label, i64 *out) {
    i64 n = 3 * k;
    for (i64 p = 0; p < n; p++)
        if (fe[p] < 0 || fe[p] >= n_edges) return -1;
    int direct = n_edges <= 8 * n + 1024;
    uint64_t cap = 1;
    while (!direct && cap < 2 * (uint64_t)n) cap <<= 1;
    i64 slots = direct ? n_edges : (i64)cap;
    i64 *parent = malloc((size_t)(k > 0 ? k : 1) * sizeof(i64));
    i64 *last = malloc((size_t)(slots > 0 ? slots : 1) * sizeof(i64));
    i64 *key = direct ? NULL : malloc((size_t)cap * sizeof(i64));
    if (!parent || !last || (!direct && !key)) {
        free(parent);
        free(last);
        free(key);
        return -2;
    }
    for (i64 i = 0; i < k; i++) parent[i] = i;
    if (direct)
        for (i64 i = 0; i < slots; i++) last[i] = -1;
    else
        memset(key, 0xff, (size_t)cap * sizeof(i64)); /* every key -1: empty */
    for (i64 p = 0; p < n; p++) {
        i64 e = fe[p], f = p / 3, h = e;
        if (!direct) {
            h = (i64)(((uint64_t)e * 0x9E3779B97F4A7C15ull) & (cap - 1));
            while (key[h] >= 0 && key[h] != e) h = (i64)(((uint64_t)h + 1) & (cap - 1));
            if (key[h] < 0) {
                key[h] = e;
                last[h] = -1;
            }
        }
        i64 g = last[h];
        last[h] = f;
        if (g >= 0 && (!label || label[g] == label[f])) join(parent, g, f);
    }
    i64 count = number_roots(parent, k, out);
    free(parent);
    free(last);
    free(key);
    return count;
}

/* the vertices (sorted, into out; returns how many, -2 when out of memory) where the faces whose three
 * labels agree (and are >= 0) form two or more fans: two or more of their boundary half-edges (on an edge
 * no other such face uses) start there.  faces and face_edges: nf * 3, label: n per vertex, edges in
 * 0..n_edges. */
i64 region_pinches(i64 n, i64 nf, i64 n_edges, const i64 *faces, const i64 *face_edges, const i64 *label, i64 *out) {
    uint8_t *count = calloc((size_t)(n_edges > 0 ? n_edges : 1), 1);
    uint8_t *starts = calloc((size_t)(n > 0 ? n : 1), 1);
    if (!count || !starts) {
        free(count);
        free(starts);
        return -2;
    }
    for (i64 f = 0; f < nf; f++) {
        const i64 *t = faces + 3 * f;
        i64 k = label[t[0]];
        if (k < 0 || label[t[1]] != k || label[t[2]] != k) continue;
        for (int j = 0; j < 3; j++)
            if (count[face_edges[3 * f + j]] < 2) count[face_edges[3 * f + j]]++;
    }
    for (i64 f = 0; f < nf; f++) {
        const i64 *t = faces + 3 * f;
        i64 k = label[t[0]];
        if (k < 0 || label[t[1]] != k || label[t[2]] != k) continue;
        for (int j = 0; j < 3; j++) /* half-edge j of a face starts at its corner j */
            if (count[face_edges[3 * f + j]] == 1 && starts[t[j]] < 2) starts[t[j]]++;
    }
    i64 m = 0;
    for (i64 v = 0; v < n; v++)
        if (starts[v] >= 2) out[m++] = v;
    free(count);
    free(starts);
    return m;
}

/* labels (m) of the components of the m vertices ids (in 0..n, no repeats) through the mesh edges of the
 * adjacency rows (indptr, indices over n vertices, int32 as scipy keeps them) between two of them whose values (m, one per id) differ
 * by at most step: what edge_components gives on those edges (numbered by smallest position in ids).
 * Returns the number of components, -1 for an id out of range or repeated, -2 when out of memory. */
i64 subset_components(i64 n, i64 m, const i64 *ids, const double *values, double step, const int32_t *indptr,
                      const int32_t *indices, i64 *label) {
    /* position + 1 of each vertex in ids, 0: not in ids; kept zeroed from call to call by each thread (a
     * fresh array would fault in every page the ids touch again) */
    static __thread int32_t *local_buf;
    static __thread i64 local_n;
    if (n > local_n || !local_buf) {
        free(local_buf);
        local_n = n > 0 ? n : 1;
        local_buf = calloc((size_t)local_n, sizeof(int32_t));
        if (!local_buf) local_n = 0;
    }
    int32_t *local = local_buf;
    i64 *parent = malloc((size_t)(m > 0 ? m : 1) * sizeof(i64));
    if (!local || !parent || m >= INT32_MAX) {
        free(parent);
        return -2;
    }
    for (i64 i = 0; i < m; i++) {
        if (ids[i] < 0 || ids[i] >= n || local[ids[i]]) {
            for (i64 j = 0; j < i; j++) local[ids[j]] = 0;
            free(parent);
            return -1;
        }
        local[ids[i]] = (int32_t)(i + 1);
        parent[i] = i;
    }
    for (i64 i = 0; i < m; i++)
        for (i64 q = indptr[ids[i]]; q < indptr[ids[i] + 1]; q++) {
            i64 j = (i64)local[indices[q]] - 1;
            if (j > i && fabs(values[i] - values[j]) <= step) join(parent, i, j);
        }
    i64 count = number_roots(parent, m, label);
    for (i64 i = 0; i < m; i++) local[ids[i]] = 0;
    free(parent);
    return count;
}
