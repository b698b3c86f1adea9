/* Connected components of an undirected graph given as edge lists (planemesh.topology.edge_components).
 *
 * Union-find with path halving; a root is always the smallest node of its set (the larger root is hung
 * under the smaller), so numbering the roots in node order gives each component the label scipy's
 * connected_components gives it: components numbered by their smallest node.  No sparse matrix is
 * built: on a million-face mesh the coo -> csr conversion and scipy's validation cost more than the
 * search itself.
 *
 * Plain C99, no Python headers: loaded with ctypes by planemesh/native.
 */
#include <stdint.h>
#include <stdlib.h>

typedef int64_t i64;

static i64 find(i64 *parent, i64 x) {
    while (parent[x] != x) {
        parent[x] = parent[parent[x]];
        x = parent[x];
    }
    return x;
}

/* labels (n) of the components of the graph on n nodes with the m edges (a[i], b[i]); returns their
 * number, -1 when a node index is out of range, -2 when out of memory */
i64 edge_components(i64 n, i64 m, const i64 *a, const i64 *b, i64 *label) {
    for (i64 i = 0; i < m; i++)
        if (a[i] < 0 || a[i] >= n || b[i] < 0 || b[i] >= n) return -1;
    i64 *parent = malloc((size_t)(n > 0 ? n : 1) * sizeof(i64));
    if (!parent) return -2;
    for (i64 i = 0; i < n; i++) parent[i] = i;
    for (i64 i = 0; i < m; i++) {
        i64 ra = find(parent, a[i]), rb = find(parent, b[i]);
        if (ra < rb)
            parent[rb] = ra;
        else if (rb < ra)
            parent[ra] = rb;
    }
    i64 count = 0;
    for (i64 i = 0; i < n; i++) {
        i64 r = find(parent, i); /* r <= i: labelled already when r < i */
        label[i] = r == i ? count++ : label[r];
    }
    free(parent);
    return count;
}
