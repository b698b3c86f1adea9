# cython: language_level=3, boundscheck=False, wraparound=False
"""The compiled kernels of planemesh as one CPython extension, built at install time.

Each function here calls the C entry point of the same name (its prototype in ``kernels.h``, so a call with
the wrong argument types or count does not compile) with the GIL released.  Array arguments are numpy
arrays (any shape), checked before the call: the element type and size the C side reads, C-contiguous,
writable where the kernel writes; an argument the C side may leave out accepts None.  A mismatch raises
``TypeError`` or ``BufferError`` instead of handing the kernel memory it would misread.
"""

from cpython.buffer cimport (
    PyBUF_C_CONTIGUOUS,
    PyBUF_FORMAT,
    PyBUF_WRITABLE,
    PyBuffer_Release,
    PyObject_GetBuffer,
)
from libc.stdint cimport int8_t, int32_t, int64_t, uint8_t


cdef extern from "kernels.h" nogil:
    int64_t c_concise_collapse "concise_collapse"(
        int64_t n, int64_t nf, const double *v, const double *origin, const double *cap, const int64_t *member,
        const int64_t *rank, const uint8_t *frozen, int64_t *faces, int64_t *source, uint8_t *alive,
        uint8_t *removable, double *err, double tol, double max_turn_deg, double min_angle_deg, double size,
        int64_t max_fan, int64_t threads, int64_t use_cache)
    int64_t c_edge_components "edge_components"(int64_t n, int64_t m, const int64_t *a, const int64_t *b,
                                                  int64_t *label)
    int64_t c_face_components "face_components"(int64_t k, int64_t n_edges, const int64_t *fe,
                                                  const int64_t *label, int64_t *out)
    int64_t c_region_pinches "region_pinches"(int64_t n, int64_t nf, int64_t n_edges, const int64_t *faces,
                                                const int64_t *face_edges, const int64_t *label, int64_t *out)
    int64_t c_subset_components "subset_components"(int64_t n, int64_t m, const int64_t *ids,
                                                      const double *values, double step, const int32_t *indptr,
                                                      const int32_t *indices, int64_t *label)
    int64_t c_graded_points "graded_points"(
        const double *xy, int64_t n_seg, const int64_t *seg, const double *seglen, int64_t n0,
        const double *centres0, const double *da, const double *db, double size0, double margin, double rate,
        double min_cell, double smallest, double tie, int64_t max_levels, double *out, int64_t cap)
    int64_t c_grid_keep "grid_keep"(const double *xy, int64_t n_seg, const int64_t *seg, int64_t n_grid,
                                    const double *grid, int64_t n_samples, const double *samples, double radius,
                                    uint8_t *keep)
    int64_t c_mesh_edges "mesh_edges"(int64_t n, int64_t nf, const int64_t *faces, int64_t *face_edges,
                                      int64_t *edges, int64_t *edge_face_count)
    int64_t c_edge_adjacency "edge_adjacency"(int64_t n, int64_t ne, const int64_t *edges, int64_t *indptr,
                                              int64_t *indices)
    int64_t c_patch_counts "patch_counts"(int64_t k, int64_t n_edges, int64_t n_vertices, const int64_t *faces,
                                          const int64_t *fe, int64_t *bnd, int64_t *odd, int64_t *wrong,
                                          int64_t *verts, int64_t *in_patch, int64_t *sizes)
    int64_t c_orientation_conflicts "orientation_conflicts"(int64_t nf, int64_t n_edges, const int64_t *faces,
                                                            const int64_t *face_edges,
                                                            const int64_t *edge_face_count)
    int64_t c_vertex_normal_sums "vertex_normal_sums"(int64_t n, int64_t nf, const int64_t *faces,
                                                      const double *fn, double *out)
    int64_t c_ring_sums "ring_sums"(int64_t n, const int32_t *indptr, const int32_t *indices, const double *x,
                                    double *y)
    int64_t c_face_normal_rows "face_normal_rows"(int64_t nf, int64_t nv, const double *v, const int64_t *faces,
                                                  double *out)
    int64_t c_corner_counts "corner_counts"(int64_t nf, int64_t n, const int64_t *faces, const uint8_t *mask,
                                            int8_t *out)
    int64_t c_douglas_peucker "douglas_peucker"(int64_t runs, const double *xy, const int64_t *s0,
                                                const int64_t *n, const int64_t *lo, const int64_t *hi,
                                                double tolerance, uint8_t *keep)
    int64_t c_self_intersections "self_intersections"(int64_t nv, const double *v, int64_t nf,
                                                       const int64_t *faces, const uint8_t *query, int64_t cap,
                                                       int64_t *pairs, int64_t threads)
    int64_t c_select_faces "select_faces"(int64_t nf, int64_t n, const int64_t *faces, const uint8_t *mask,
                                          int64_t at_least, const uint8_t *skip, const uint8_t *also,
                                          int64_t *out)


# the buffer format characters of each kind of element (numpy's int64 is 'l' on LP64 systems, 'q' on Windows)
cdef str _SIGNED = "bhilq"
cdef str _UNSIGNED = "BHILQ"
cdef str _FLOAT = "fd"


cdef class _Array:
    """A held buffer of one array argument: its address, released when the wrapper returns."""

    cdef Py_buffer view
    cdef bint held
    cdef void *ptr

    def __cinit__(self, object array, str name, str kinds, Py_ssize_t itemsize, bint write, bint optional=False):
        self.held = False
        self.ptr = NULL
        if array is None:
            if optional:
                return
            raise TypeError(f"{name}: an array is needed, not None")
        flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT
        if write:
            flags |= PyBUF_WRITABLE
        PyObject_GetBuffer(array, &self.view, flags)
        self.held = True
        fmt = (<bytes> self.view.format).decode("ascii") if self.view.format != NULL else "B"
        code = fmt.lstrip("@=<>!")
        if self.view.itemsize != itemsize or len(code) != 1 or code not in kinds:
            raise TypeError(f"{name}: expected {itemsize}-byte elements of kind {kinds!r}, got format {fmt!r}")
        self.ptr = self.view.buf

    def __dealloc__(self):
        if self.held:
            PyBuffer_Release(&self.view)


cdef inline _Array _i64(object a, str name, bint write=False, bint optional=False):
    return _Array(a, name, _SIGNED, 8, write, optional)


cdef inline _Array _i32(object a, str name, bint write=False):
    return _Array(a, name, _SIGNED, 4, write)


cdef inline _Array _i8(object a, str name, bint write=False):
    return _Array(a, name, _SIGNED, 1, write)


cdef inline _Array _u8(object a, str name, bint write=False, bint optional=False):
    return _Array(a, name, _UNSIGNED, 1, write, optional)


cdef inline _Array _f64(object a, str name, bint write=False):
    return _Array(a, name, _FLOAT, 8, write)


def concise_collapse(int64_t n, int64_t nf, v, origin, cap, member, rank, frozen, faces, source, alive,
                     removable, err, double tol, double max_turn_deg, double min_angle_deg, double size,
                     int64_t max_fan, int64_t threads, bint use_cache=True):
    cdef _Array a_v = _f64(v, "v"), a_origin = _f64(origin, "origin"), a_cap = _f64(cap, "cap")
    cdef _Array a_member = _i64(member, "member"), a_rank = _i64(rank, "rank"), a_frozen = _u8(frozen, "frozen")
    cdef _Array a_faces = _i64(faces, "faces", True), a_source = _i64(source, "source", True)
    cdef _Array a_alive = _u8(alive, "alive", True), a_removable = _u8(removable, "removable", True)
    cdef _Array a_err = _f64(err, "err", True)
    cdef int64_t r
    with nogil:
        r = c_concise_collapse(n, nf, <const double *> a_v.ptr, <const double *> a_origin.ptr,
                               <const double *> a_cap.ptr, <const int64_t *> a_member.ptr,
                               <const int64_t *> a_rank.ptr, <const uint8_t *> a_frozen.ptr, <int64_t *> a_faces.ptr,
                               <int64_t *> a_source.ptr, <uint8_t *> a_alive.ptr, <uint8_t *> a_removable.ptr,
                               <double *> a_err.ptr, tol, max_turn_deg, min_angle_deg, size, max_fan, threads,
                               1 if use_cache else 0)
    return r


def edge_components(int64_t n, int64_t m, a, b, label):
    cdef _Array x = _i64(a, "a"), y = _i64(b, "b"), out = _i64(label, "label", True)
    cdef int64_t r
    with nogil:
        r = c_edge_components(n, m, <const int64_t *> x.ptr, <const int64_t *> y.ptr, <int64_t *> out.ptr)
    return r


def face_components(int64_t k, int64_t n_edges, fe, label, out):
    cdef _Array a_fe = _i64(fe, "fe"), a_label = _i64(label, "label", False, True)
    cdef _Array a_out = _i64(out, "out", True)
    cdef int64_t r
    with nogil:
        r = c_face_components(k, n_edges, <const int64_t *> a_fe.ptr, <const int64_t *> a_label.ptr,
                              <int64_t *> a_out.ptr)
    return r


def region_pinches(int64_t n, int64_t nf, int64_t n_edges, faces, face_edges, label, out):
    cdef _Array a_faces = _i64(faces, "faces"), a_fe = _i64(face_edges, "face_edges")
    cdef _Array a_label = _i64(label, "label"), a_out = _i64(out, "out", True)
    cdef int64_t r
    with nogil:
        r = c_region_pinches(n, nf, n_edges, <const int64_t *> a_faces.ptr, <const int64_t *> a_fe.ptr,
                             <const int64_t *> a_label.ptr, <int64_t *> a_out.ptr)
    return r


def subset_components(int64_t n, int64_t m, ids, values, double step, indptr, indices, label):
    cdef _Array a_ids = _i64(ids, "ids"), a_values = _f64(values, "values")
    cdef _Array a_indptr = _i32(indptr, "indptr"), a_indices = _i32(indices, "indices")
    cdef _Array a_label = _i64(label, "label", True)
    cdef int64_t r
    with nogil:
        r = c_subset_components(n, m, <const int64_t *> a_ids.ptr, <const double *> a_values.ptr, step,
                                <const int32_t *> a_indptr.ptr, <const int32_t *> a_indices.ptr,
                                <int64_t *> a_label.ptr)
    return r


def graded_points(xy, int64_t n_seg, seg, seglen, int64_t n0, centres0, da, db, double size0, double margin,
                  double rate, double min_cell, double smallest, double tie, int64_t max_levels, out, int64_t cap):
    cdef _Array a_xy = _f64(xy, "xy"), a_seg = _i64(seg, "seg"), a_seglen = _f64(seglen, "seglen")
    cdef _Array a_c0 = _f64(centres0, "centres0"), a_da = _f64(da, "da"), a_db = _f64(db, "db")
    cdef _Array a_out = _f64(out, "out", True)
    cdef int64_t r
    with nogil:
        r = c_graded_points(<const double *> a_xy.ptr, n_seg, <const int64_t *> a_seg.ptr,
                            <const double *> a_seglen.ptr, n0, <const double *> a_c0.ptr,
                            <const double *> a_da.ptr, <const double *> a_db.ptr, size0, margin, rate, min_cell,
                            smallest, tie, max_levels, <double *> a_out.ptr, cap)
    return r


def grid_keep(xy, int64_t n_seg, seg, int64_t n_grid, grid, int64_t n_samples, samples, double radius, keep):
    cdef _Array a_xy = _f64(xy, "xy"), a_seg = _i64(seg, "seg"), a_grid = _f64(grid, "grid")
    cdef _Array a_samples = _f64(samples, "samples"), a_keep = _u8(keep, "keep", True)
    cdef int64_t r
    with nogil:
        r = c_grid_keep(<const double *> a_xy.ptr, n_seg, <const int64_t *> a_seg.ptr, n_grid,
                        <const double *> a_grid.ptr, n_samples, <const double *> a_samples.ptr, radius,
                        <uint8_t *> a_keep.ptr)
    return r


def mesh_edges(int64_t n, int64_t nf, faces, face_edges, edges, edge_face_count):
    cdef _Array a_faces = _i64(faces, "faces"), a_fe = _i64(face_edges, "face_edges", True)
    cdef _Array a_edges = _i64(edges, "edges", True), a_count = _i64(edge_face_count, "edge_face_count", True)
    cdef int64_t r
    with nogil:
        r = c_mesh_edges(n, nf, <const int64_t *> a_faces.ptr, <int64_t *> a_fe.ptr, <int64_t *> a_edges.ptr,
                         <int64_t *> a_count.ptr)
    return r


def edge_adjacency(int64_t n, int64_t ne, edges, indptr, indices):
    cdef _Array a_edges = _i64(edges, "edges"), a_indptr = _i64(indptr, "indptr", True)
    cdef _Array a_indices = _i64(indices, "indices", True)
    cdef int64_t r
    with nogil:
        r = c_edge_adjacency(n, ne, <const int64_t *> a_edges.ptr, <int64_t *> a_indptr.ptr,
                             <int64_t *> a_indices.ptr)
    return r


def patch_counts(int64_t k, int64_t n_edges, int64_t n_vertices, faces, fe, bnd, odd, wrong, verts, in_patch,
                 sizes):
    cdef _Array a_faces = _i64(faces, "faces"), a_fe = _i64(fe, "fe")
    cdef _Array a_bnd = _i64(bnd, "bnd", True), a_odd = _i64(odd, "odd", True)
    cdef _Array a_wrong = _i64(wrong, "wrong", True), a_verts = _i64(verts, "verts", True)
    cdef _Array a_in = _i64(in_patch, "in_patch", True), a_sizes = _i64(sizes, "sizes", True)
    cdef int64_t r
    with nogil:
        r = c_patch_counts(k, n_edges, n_vertices, <const int64_t *> a_faces.ptr, <const int64_t *> a_fe.ptr,
                           <int64_t *> a_bnd.ptr, <int64_t *> a_odd.ptr, <int64_t *> a_wrong.ptr,
                           <int64_t *> a_verts.ptr, <int64_t *> a_in.ptr, <int64_t *> a_sizes.ptr)
    return r


def orientation_conflicts(int64_t nf, int64_t n_edges, faces, face_edges, edge_face_count):
    cdef _Array a_faces = _i64(faces, "faces"), a_fe = _i64(face_edges, "face_edges")
    cdef _Array a_count = _i64(edge_face_count, "edge_face_count")
    cdef int64_t r
    with nogil:
        r = c_orientation_conflicts(nf, n_edges, <const int64_t *> a_faces.ptr, <const int64_t *> a_fe.ptr,
                                    <const int64_t *> a_count.ptr)
    return r


def vertex_normal_sums(int64_t n, int64_t nf, faces, fn, out):
    cdef _Array a_faces = _i64(faces, "faces"), a_fn = _f64(fn, "fn"), a_out = _f64(out, "out", True)
    cdef int64_t r
    with nogil:
        r = c_vertex_normal_sums(n, nf, <const int64_t *> a_faces.ptr, <const double *> a_fn.ptr,
                                 <double *> a_out.ptr)
    return r


def ring_sums(int64_t n, indptr, indices, x, y):
    cdef _Array a_indptr = _i32(indptr, "indptr"), a_indices = _i32(indices, "indices")
    cdef _Array a_x = _f64(x, "x"), a_y = _f64(y, "y", True)
    cdef int64_t r
    with nogil:
        r = c_ring_sums(n, <const int32_t *> a_indptr.ptr, <const int32_t *> a_indices.ptr,
                        <const double *> a_x.ptr, <double *> a_y.ptr)
    return r


def face_normal_rows(int64_t nf, int64_t nv, v, faces, out):
    cdef _Array a_v = _f64(v, "v"), a_faces = _i64(faces, "faces"), a_out = _f64(out, "out", True)
    cdef int64_t r
    with nogil:
        r = c_face_normal_rows(nf, nv, <const double *> a_v.ptr, <const int64_t *> a_faces.ptr,
                               <double *> a_out.ptr)
    return r


def corner_counts(int64_t nf, int64_t n, faces, mask, out):
    cdef _Array a_faces = _i64(faces, "faces"), a_mask = _u8(mask, "mask"), a_out = _i8(out, "out", True)
    cdef int64_t r
    with nogil:
        r = c_corner_counts(nf, n, <const int64_t *> a_faces.ptr, <const uint8_t *> a_mask.ptr,
                            <int8_t *> a_out.ptr)
    return r


def douglas_peucker(int64_t runs, xy, s0, n, lo, hi, double tolerance, keep):
    cdef _Array a_xy = _f64(xy, "xy"), a_s0 = _i64(s0, "s0"), a_n = _i64(n, "n")
    cdef _Array a_lo = _i64(lo, "lo"), a_hi = _i64(hi, "hi"), a_keep = _u8(keep, "keep", True)
    cdef int64_t r
    with nogil:
        r = c_douglas_peucker(runs, <const double *> a_xy.ptr, <const int64_t *> a_s0.ptr,
                              <const int64_t *> a_n.ptr, <const int64_t *> a_lo.ptr, <const int64_t *> a_hi.ptr,
                              tolerance, <uint8_t *> a_keep.ptr)
    return r


def select_faces(int64_t nf, int64_t n, faces, mask, int64_t at_least, skip, also, out):
    cdef _Array a_faces = _i64(faces, "faces"), a_mask = _u8(mask, "mask")
    cdef _Array a_skip = _u8(skip, "skip", False, True), a_also = _u8(also, "also", False, True)
    cdef _Array a_out = _i64(out, "out", True)
    cdef int64_t r
    with nogil:
        r = c_select_faces(nf, n, <const int64_t *> a_faces.ptr, <const uint8_t *> a_mask.ptr, at_least,
                           <const uint8_t *> a_skip.ptr, <const uint8_t *> a_also.ptr, <int64_t *> a_out.ptr)
    return r


def self_intersections(int64_t nv, v, int64_t nf, faces, query, int64_t cap, pairs, int64_t threads=1):
    cdef _Array a_v = _f64(v, "v"), a_faces = _i64(faces, "faces"), a_query = _u8(query, "query", False, True)
    cdef _Array a_pairs = _i64(pairs, "pairs", True)
    cdef int64_t r
    with nogil:
        r = c_self_intersections(nv, <const double *> a_v.ptr, nf, <const int64_t *> a_faces.ptr,
                                 <const uint8_t *> a_query.ptr, cap, <int64_t *> a_pairs.ptr, threads)
    return r
