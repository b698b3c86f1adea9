/* The edges of a triangle mesh and its vertex adjacency (planemesh.topology.build_topology), without a sort
 * of all half-edges.
 *
 * A half-edge's undirected edge is (lo, hi), its two vertices in order.  The half-edges are bucketed by lo
 * (a counting sort, linear), each bucket is sorted by hi (a few entries: insertion sort; a hub's many: a
 * merge sort), and the distinct (lo, hi) pairs numbered in that order are exactly np.unique of the keys
 * lo * N + hi that the numpy path sorts.  The adjacency's rows come out sorted too: row v holds first its
 * neighbours below v (edges (a, v), met in order of a) and then those above (edges (v, b), in order of b).
 *
 * Plain C99, no Python headers: loaded with ctypes by planemesh/native.
 */
#include <stdint.h>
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
