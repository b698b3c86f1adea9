/* The compiled kernels of planemesh: one prototype per entry point, included by each kernel's source (so a
 * definition that drifts from its prototype does not compile) and by the extension module _kernels.pyx (so a
 * call that passes the wrong types does not compile either).
 *
 * Every entry point returns an int64: a count, or a negative code (-1: out of memory; -2: an index out of
 * range) that the Python side turns into an exception.  Arrays are C-contiguous; the Python wrappers check
 * their dtype and layout before the call.
 */
#ifndef PLANEMESH_KERNELS_H
#define PLANEMESH_KERNELS_H

#include <stdint.h>

/* collapse.c: the greedy half-edge collapses of the concise seams (planemesh.refine.concise) */
int64_t concise_collapse(int64_t n, int64_t nf, const double *v, const double *origin, const double *cap,
                         const int64_t *member, const int64_t *rank, const uint8_t *frozen, int64_t *faces,
                         int64_t *source, uint8_t *alive, uint8_t *removable, double *err, double tol,
                         double max_turn_deg, double min_angle_deg, double size, int64_t max_fan, int64_t threads,
                         int64_t use_cache);

/* components.c: union-finds */
int64_t edge_components(int64_t n, int64_t m, const int64_t *a, const int64_t *b, int64_t *label);
int64_t face_components(int64_t k, int64_t n_edges, const int64_t *fe, const int64_t *label, int64_t *out);
int64_t region_pinches(int64_t n, int64_t nf, int64_t n_edges, const int64_t *faces, const int64_t *face_edges,
                       const int64_t *label, int64_t *out);
int64_t subset_components(int64_t n, int64_t m, const int64_t *ids, const double *values, double step,
                          const int32_t *indptr, const int32_t *indices, int64_t *label);

/* grading.c: the graded points' quadtree and the plain grid's margin */
int64_t graded_points(const double *xy, int64_t n_seg, const int64_t *seg, const double *seglen, int64_t n0,
                      const double *centres0, const double *da, const double *db, double size0, double margin,
                      double rate, double min_cell, double smallest, double tie, int64_t max_levels, double *out,
                      int64_t cap);
int64_t grid_keep(const double *xy, int64_t n_seg, const int64_t *seg, int64_t n_grid, const double *grid,
                  int64_t n_samples, const double *samples, double radius, uint8_t *keep);

/* topology.c: edges, adjacency, patch counts, normals, orientation, corner counts, Douglas-Peucker */
int64_t mesh_edges(int64_t n, int64_t nf, const int64_t *faces, int64_t *face_edges, int64_t *edges,
                   int64_t *edge_face_count);
int64_t edge_adjacency(int64_t n, int64_t ne, const int64_t *edges, int64_t *indptr, int64_t *indices);
int64_t patch_counts(int64_t k, int64_t n_edges, int64_t n_vertices, const int64_t *faces, const int64_t *fe,
                     int64_t *bnd, int64_t *odd, int64_t *wrong, int64_t *verts, int64_t *in_patch, int64_t *sizes);
int64_t orientation_conflicts(int64_t nf, int64_t n_edges, const int64_t *faces, const int64_t *face_edges,
                              const int64_t *edge_face_count);
int64_t vertex_normal_sums(int64_t n, int64_t nf, const int64_t *faces, const double *fn, double *out);
int64_t ring_sums(int64_t n, const int32_t *indptr, const int32_t *indices, const double *x, double *y);
int64_t face_normal_rows(int64_t nf, int64_t nv, const double *v, const int64_t *faces, double *out);
int64_t corner_counts(int64_t nf, int64_t n, const int64_t *faces, const uint8_t *mask, int8_t *out);
int64_t douglas_peucker(int64_t runs, const double *xy, const int64_t *s0, const int64_t *n, const int64_t *lo,
                        const int64_t *hi, double tolerance, uint8_t *keep);
int64_t select_faces(int64_t nf, int64_t n, const int64_t *faces, const uint8_t *mask, int64_t at_least,
                     const uint8_t *skip, const uint8_t *also, int64_t *out);

/* intersect.c: the self-intersecting face pairs of a mesh, exact predicates (planemesh.intersections) */
int64_t self_intersections(int64_t nv, const double *v, int64_t nf, const int64_t *faces, const uint8_t *query,
                           int64_t cap, int64_t *pairs, int64_t threads);
/* intersect.c, for the collapse kernel (not wrapped): a face's projection axis (-1: no area), and whether faces
 * f and g (vertex ids into v, with their axes) intersect */
int face_axis(const double *v, const int64_t *f);
int faces_cross(const double *v, const int64_t *f, const int64_t *g, int af, int ag);

#endif
