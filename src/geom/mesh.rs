//! Triangle-mesh obstacles: exact closest points and signed distances, used for the
//! ghost points of `upres` (§2.3.5) and the SDF boundaries of `smoke` (§3.6, "a coarse
//! regular grid … of mesh triangles in each cell").
//!
//! - **Closest point** on a triangle: the Voronoi-region tests of Ericson, *Real-Time
//!   Collision Detection* §5.1.5 (vertex, edge or face region, in that order), which also say
//!   which feature of the triangle the closest point lies on.
//! - **Sign**: angle-weighted pseudonormals (Bærentzen & Aanæs 2005). The sign of
//!   `(p − c) · N` is taken with `N` the pseudonormal of the feature that holds the closest
//!   point `c`: the face normal inside a face, the sum of the two face normals on an edge, and
//!   the incident face normals weighted by their angles at a vertex. For a closed, consistently
//!   oriented mesh this is exactly inside/outside, also for points whose closest point is an
//!   edge or a vertex (where the face normals alone disagree). For an open mesh the sign is
//!   only the local side of the surface; [`TriMesh::is_closed`] lets callers warn.
//! - **Acceleration**: a uniform grid over the mesh bounds (cell ≈ 3 mean edge lengths, at
//!   most [`MAX_GRID_CELLS`] cells) whose cells list the triangles whose bounding boxes overlap
//!   them. A query visits cells in growing rings around the query's cell and stops as soon as
//!   every unvisited cell is farther than the best distance found, so the answer is exactly
//!   the brute-force one ([`TriMesh::closest_brute_force`]).
//!
//! Orientation: triangles are counter-clockwise seen from outside. A closed mesh whose
//! enclosed volume comes out negative (inward-facing) is flipped on construction, and
//! [`TriMesh::orientation_flipped`] reports it.

use super::shape::{Aabb, Closest, Transform};
use super::vec3::V3;
use crate::math::Real;

/// The most cells the acceleration grid may have.
pub const MAX_GRID_CELLS: usize = 1 << 21;

/// The most (cell, triangle) entries the acceleration grid may hold before its cells are
/// made coarser (long thin triangles overlap many cells).
const MAX_GRID_ENTRIES: usize = 1 << 26;

/// Why a triangle mesh cannot be built.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum MeshError {
    /// No triangles at all.
    #[error("mesh has no triangles ({vertices} vertices)")]
    NoTriangles { vertices: usize },
    /// A triangle refers to a vertex that does not exist.
    #[error("triangle {triangle}: vertex index {index} out of range ({vertices} vertices)")]
    IndexOutOfRange {
        triangle: usize,
        index: u64,
        vertices: usize,
    },
    /// A vertex with a NaN or infinite coordinate.
    #[error("vertex {vertex}: not finite ({}, {}, {})", .value[0], .value[1], .value[2])]
    NonFiniteVertex { vertex: usize, value: [Real; 3] },
    /// More vertices than a `u32` index can address.
    #[error("mesh has {vertices} vertices, more than the limit of {}", u32::MAX)]
    TooManyVertices { vertices: usize },
}

/// How the triangles fit together (see [`TriMesh::topology`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Topology {
    /// Edges used by only one triangle (holes).
    pub boundary_edges: usize,
    /// Edges used by three or more triangles.
    pub nonmanifold_edges: usize,
    /// Edges shared by two triangles that traverse it in the same direction (the two faces
    /// disagree about which side is outside).
    pub misoriented_edges: usize,
    /// Triangles that repeat a vertex index.
    pub degenerate_triangles: usize,
}

impl Topology {
    /// Every edge is shared by exactly two triangles with consistent orientation, and no
    /// triangle repeats a vertex: the mesh bounds a solid, and its sign is inside/outside.
    pub fn is_closed(&self) -> bool {
        self.boundary_edges == 0
            && self.nonmanifold_edges == 0
            && self.misoriented_edges == 0
            && self.degenerate_triangles == 0
    }
}

/// Which part of a triangle holds a closest point. Edge `k` joins corners `k` and `k + 1`
/// (mod 3).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Feature {
    Face,
    Edge(u8),
    Vertex(u8),
}

/// The nearest triangle found so far.
#[derive(Clone, Copy, Debug)]
struct Hit {
    triangle: usize,
    point: V3,
    feature: Feature,
    dist2: Real,
}

impl Hit {
    const NONE: Hit = Hit {
        triangle: usize::MAX,
        point: V3::ZERO,
        feature: Feature::Face,
        dist2: Real::INFINITY,
    };
}

/// A triangle mesh with precomputed pseudonormals and an acceleration grid; immutable once
/// built. Share it between shapes with `Arc`.
#[derive(Clone, Debug)]
pub struct TriMesh {
    vertices: Vec<V3>,
    triangles: Vec<[u32; 3]>,
    /// Unit face normals (zero for a zero-area triangle).
    face_normals: Vec<V3>,
    /// Per triangle, per edge `k` (corners `k`, `k+1`): the sum of the unit normals of the
    /// triangles sharing that edge (unnormalised; only its direction is used).
    edge_normals: Vec<[V3; 3]>,
    /// Angle-weighted vertex pseudonormals (unnormalised).
    vertex_normals: Vec<V3>,
    topology: Topology,
    flipped: bool,
    aabb: Aabb,
    mean_edge: Real,
    grid: Grid,
}

impl TriMesh {
    /// Builds a mesh from vertices and counter-clockwise (seen from outside) triangles.
    ///
    /// Errors: no triangles, an index out of range, a non-finite vertex, more than `u32::MAX`
    /// vertices. Zero-area triangles are accepted (they never hold a closest point that
    /// another triangle does not also hold).
    pub fn new(vertices: Vec<V3>, triangles: Vec<[u32; 3]>) -> Result<TriMesh, MeshError> {
        if vertices.len() > u32::MAX as usize {
            return Err(MeshError::TooManyVertices {
                vertices: vertices.len(),
            });
        }
        if triangles.is_empty() {
            return Err(MeshError::NoTriangles {
                vertices: vertices.len(),
            });
        }
        if let Some(i) = vertices.iter().position(|v| !v.is_finite()) {
            return Err(MeshError::NonFiniteVertex {
                vertex: i,
                value: vertices[i].0,
            });
        }
        for (t, tri) in triangles.iter().enumerate() {
            if let Some(&i) = tri.iter().find(|&&i| i as usize >= vertices.len()) {
                return Err(MeshError::IndexOutOfRange {
                    triangle: t,
                    index: i.into(),
                    vertices: vertices.len(),
                });
            }
        }
        let mut triangles = triangles;
        let aabb = Aabb::from_points(triangles.iter().flatten().map(|&i| vertices[i as usize]));
        let (topology, edge_groups) = edge_topology(&triangles);
        let flipped = topology.is_closed() && signed_volume(&vertices, &triangles, &aabb) < 0.0;
        if flipped {
            for t in &mut triangles {
                t.swap(1, 2);
            }
        }
        let face_normals: Vec<V3> = triangles
            .iter()
            .map(|t| {
                let [a, b, c] = corners(&vertices, t);
                (b - a).cross(c - a).normalized()
            })
            .collect();
        let edge_normals = edge_pseudonormals(&triangles, &face_normals, &edge_groups, flipped);
        let vertex_normals = vertex_pseudonormals(&vertices, &triangles, &face_normals);
        let mean_edge = mean_edge_length(&vertices, &triangles);
        let grid = Grid::build(&vertices, &triangles, &aabb, mean_edge);
        Ok(TriMesh {
            vertices,
            triangles,
            face_normals,
            edge_normals,
            vertex_normals,
            topology,
            flipped,
            aabb,
            mean_edge,
            grid,
        })
    }

    /// The vertices.
    pub fn vertices(&self) -> &[V3] {
        &self.vertices
    }

    /// The triangles (vertex indices, counter-clockwise seen from outside; already flipped
    /// when [`Self::orientation_flipped`]).
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// Bounds of the vertices used by triangles.
    pub fn aabb(&self) -> Aabb {
        self.aabb
    }

    /// Boundary, non-manifold and misoriented edge counts.
    pub fn topology(&self) -> Topology {
        self.topology
    }

    /// Whether every edge is shared by exactly two consistently oriented triangles (so the
    /// sign of [`Self::sdf`] means inside/outside). Callers should warn on open meshes.
    pub fn is_closed(&self) -> bool {
        self.topology.is_closed()
    }

    /// Whether the input was a closed mesh facing inward, and every triangle was reversed.
    pub fn orientation_flipped(&self) -> bool {
        self.flipped
    }

    /// Mean triangle edge length.
    pub fn mean_edge_length(&self) -> Real {
        self.mean_edge
    }

    /// Cells of the acceleration grid along x, y, z.
    pub fn grid_dims(&self) -> [usize; 3] {
        self.grid.dims
    }

    /// Enclosed volume (positive for an outward-facing closed mesh).
    pub fn volume(&self) -> Real {
        signed_volume(&self.vertices, &self.triangles, &self.aabb)
    }

    /// A copy with every vertex moved by `t` (the grid is rebuilt): for meshes that move
    /// often, prefer [`crate::geom::shape::PlacedShape`], which keeps the grid. Fails only
    /// when `t` makes a vertex non-finite.
    pub fn transformed(&self, t: &Transform) -> Result<TriMesh, MeshError> {
        let vertices: Vec<V3> = self.vertices.iter().map(|&v| t.apply(v)).collect();
        TriMesh::new(vertices, self.triangles.clone())
    }

    /// Signed distance to the surface, negative inside.
    pub fn sdf(&self, p: V3) -> Real {
        self.closest(p).distance
    }

    /// Closest surface point, outward unit normal (the gradient of the signed distance; the
    /// pseudonormal when `p` is on the surface) and signed distance.
    ///
    /// A query with a NaN coordinate gets NaN back.
    pub fn closest(&self, p: V3) -> Closest {
        match self.nearest_bounded(p, Real::INFINITY) {
            Some(hit) => self.finish(p, hit),
            None => Closest::NAN,
        }
    }

    /// [`Self::closest`] when the surface is closer than `max_distance` to `p`, else `None`.
    /// Only cells within `max_distance` are searched, so far from the surface this is much
    /// cheaper than [`Self::closest`]: for ghost points and narrow-band queries.
    pub fn closest_within(&self, p: V3, max_distance: Real) -> Option<Closest> {
        let limit2 = max_distance.max(0.0).powi(2);
        self.nearest_bounded(p, limit2)
            .map(|hit| self.finish(p, hit))
    }

    /// [`Self::closest`] by testing every triangle: the oracle for the grid search.
    pub fn closest_brute_force(&self, p: V3) -> Closest {
        let mut best = Hit::NONE;
        for t in 0..self.triangles.len() {
            self.test_triangle(p, t, &mut best);
        }
        if best.triangle == usize::MAX {
            return Closest::NAN;
        }
        self.finish(p, best)
    }

    fn test_triangle(&self, p: V3, t: usize, best: &mut Hit) {
        let [a, b, c] = corners(&self.vertices, &self.triangles[t]);
        let (point, feature) = closest_on_triangle(p, a, b, c);
        let dist2 = (p - point).norm2();
        if dist2 < best.dist2 {
            *best = Hit {
                triangle: t,
                point,
                feature,
                dist2,
            };
        }
    }

    /// Grid search: rings of cells around `p`'s cell until every unvisited cell is farther
    /// than the best hit.
    ///
    /// Only triangles closer than `sqrt(limit2)` count; `None` when there is none.
    fn nearest_bounded(&self, p: V3, limit2: Real) -> Option<Hit> {
        let g = &self.grid;
        let c0 = g.cell_clamped(p);
        let max_ring = (0..3)
            .map(|i| c0[i].max(g.dims[i] - 1 - c0[i]))
            .max()
            .unwrap_or(0);
        let mut best = Hit {
            dist2: limit2,
            ..Hit::NONE
        };
        for k in 0..=max_ring {
            g.for_ring(c0, k, |cell| {
                if g.cell_box(cell).distance2(p) >= best.dist2 {
                    return;
                }
                for &t in g.cell_items(cell) {
                    let t = t as usize;
                    if g.tri_boxes[t].distance2(p) < best.dist2 {
                        self.test_triangle(p, t, &mut best);
                    }
                }
            });
            if best.dist2 <= g.unvisited_lower_bound2(p, c0, k) {
                break;
            }
        }
        (best.triangle != usize::MAX).then_some(best)
    }

    fn finish(&self, p: V3, hit: Hit) -> Closest {
        let t = hit.triangle;
        let pseudo = match hit.feature {
            Feature::Face => self.face_normals[t],
            Feature::Edge(k) => self.edge_normals[t][k as usize],
            Feature::Vertex(k) => self.vertex_normals[self.triangles[t][k as usize] as usize],
        };
        let diff = p - hit.point;
        let dist = hit.dist2.sqrt();
        let sign = if diff.dot(pseudo) < 0.0 { -1.0 } else { 1.0 };
        let scale = self.aabb.size().norm().max(Real::MIN_POSITIVE);
        let normal = if dist > 1e-12 * scale {
            diff * (sign / dist)
        } else {
            let n = pseudo.normalized();
            if n != V3::ZERO {
                n
            } else if self.face_normals[t] != V3::ZERO {
                self.face_normals[t]
            } else {
                V3::new(0.0, 0.0, 1.0)
            }
        };
        Closest {
            point: hit.point,
            normal,
            distance: sign * dist,
        }
    }
}

fn corners(vertices: &[V3], t: &[u32; 3]) -> [V3; 3] {
    [
        vertices[t[0] as usize],
        vertices[t[1] as usize],
        vertices[t[2] as usize],
    ]
}

/// Closest point to `p` on triangle `abc` and the feature holding it (Ericson §5.1.5).
pub(crate) fn closest_on_triangle(p: V3, a: V3, b: V3, c: V3) -> (V3, Feature) {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return (a, Feature::Vertex(0));
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return (b, Feature::Vertex(1));
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = ratio(d1, d1 - d3);
        return (a + ab * v, Feature::Edge(0));
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return (c, Feature::Vertex(2));
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = ratio(d2, d2 - d6);
        return (a + ac * w, Feature::Edge(2));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
        let w = ratio(d4 - d3, (d4 - d3) + (d5 - d6));
        return (b + (c - b) * w, Feature::Edge(1));
    }
    let denom = va + vb + vc;
    if denom > 0.0 && denom.is_finite() {
        let v = vb / denom;
        let w = vc / denom;
        return (a + ab * v + ac * w, Feature::Face);
    }
    // A zero-area triangle that no region test claimed (rounding): nearest of its edges.
    let mut best = (a, Feature::Vertex(0));
    let mut best_d2 = Real::INFINITY;
    for (k, (s, e)) in [(a, b), (b, c), (c, a)].into_iter().enumerate() {
        let q = closest_on_segment(p, s, e);
        let d2 = (p - q).norm2();
        if d2 < best_d2 {
            best_d2 = d2;
            best = (q, Feature::Edge(k as u8));
        }
    }
    best
}

/// `num / den` clamped to [0, 1], 0 when `den` is not positive.
fn ratio(num: Real, den: Real) -> Real {
    if den > 0.0 {
        (num / den).clamp(0.0, 1.0)
    } else {
        0.0
    }
}

fn closest_on_segment(p: V3, a: V3, b: V3) -> V3 {
    let ab = b - a;
    a + ab * ratio((p - a).dot(ab), ab.norm2())
}

/// One directed triangle edge: `(low, high, forward, triangle * 3 + slot)`.
type EdgeRef = (u32, u32, bool, usize);

/// Counts boundary / non-manifold / misoriented edges, and returns the edge references
/// sorted so that equal undirected edges are adjacent.
fn edge_topology(triangles: &[[u32; 3]]) -> (Topology, Vec<EdgeRef>) {
    let mut topo = Topology::default();
    let mut edges: Vec<EdgeRef> = Vec::with_capacity(triangles.len() * 3);
    for (t, tri) in triangles.iter().enumerate() {
        if tri[0] == tri[1] || tri[1] == tri[2] || tri[2] == tri[0] {
            topo.degenerate_triangles += 1;
        }
        for k in 0..3 {
            let (a, b) = (tri[k], tri[(k + 1) % 3]);
            if a != b {
                edges.push((a.min(b), a.max(b), a < b, t * 3 + k));
            }
        }
    }
    edges.sort_unstable();
    for group in edges.chunk_by(|x, y| (x.0, x.1) == (y.0, y.1)) {
        match group.len() {
            1 => topo.boundary_edges += 1,
            2 if group[0].2 == group[1].2 => topo.misoriented_edges += 1,
            2 => {}
            _ => topo.nonmanifold_edges += 1,
        }
    }
    (topo, edges)
}

/// Per triangle edge, the sum of the unit normals of all triangles sharing it. `flipped`
/// says the triangles were reversed (corners 1 and 2 swapped) after `groups` was built.
fn edge_pseudonormals(
    triangles: &[[u32; 3]],
    face_normals: &[V3],
    groups: &[EdgeRef],
    flipped: bool,
) -> Vec<[V3; 3]> {
    // Swapping corners 1 and 2 maps edge (0,1) → (0,2) = new slot 2, (1,2) → (2,1) = new slot
    // 1, (2,0) → (1,0) = new slot 0.
    let remap = |k: usize| if flipped { [2, 1, 0][k] } else { k };
    let mut out = vec![[V3::ZERO; 3]; triangles.len()];
    for group in groups.chunk_by(|x, y| (x.0, x.1) == (y.0, y.1)) {
        let mut sum = V3::ZERO;
        for e in group {
            sum += face_normals[e.3 / 3];
        }
        for e in group {
            out[e.3 / 3][remap(e.3 % 3)] = sum;
        }
    }
    out
}

/// Angle-weighted sums of the incident unit face normals.
fn vertex_pseudonormals(vertices: &[V3], triangles: &[[u32; 3]], face_normals: &[V3]) -> Vec<V3> {
    let mut out = vec![V3::ZERO; vertices.len()];
    for (t, tri) in triangles.iter().enumerate() {
        let n = face_normals[t];
        if n == V3::ZERO {
            continue;
        }
        let p = corners(vertices, tri);
        for k in 0..3 {
            let u = p[(k + 1) % 3] - p[k];
            let w = p[(k + 2) % 3] - p[k];
            let angle = u.cross(w).norm().atan2(u.dot(w));
            out[tri[k] as usize] += n * angle;
        }
    }
    out
}

fn mean_edge_length(vertices: &[V3], triangles: &[[u32; 3]]) -> Real {
    let mut sum = 0.0;
    for tri in triangles {
        let [a, b, c] = corners(vertices, tri);
        sum += (b - a).norm() + (c - b).norm() + (a - c).norm();
    }
    sum / (3 * triangles.len()) as Real
}

/// Σ a·(b×c)/6 with coordinates relative to the bounds' centre (less cancellation).
fn signed_volume(vertices: &[V3], triangles: &[[u32; 3]], aabb: &Aabb) -> Real {
    let o = aabb.center();
    let mut sum = 0.0;
    for tri in triangles {
        let [a, b, c] = corners(vertices, tri);
        sum += (a - o).dot((b - o).cross(c - o));
    }
    sum / 6.0
}

/// Uniform grid of triangle lists (CSR: `items[start[c]..start[c + 1]]` for cell `c`).
#[derive(Clone, Debug)]
struct Grid {
    origin: V3,
    cell: Real,
    dims: [usize; 3],
    start: Vec<usize>,
    items: Vec<u32>,
    tri_boxes: Vec<Aabb>,
}

impl Grid {
    fn build(vertices: &[V3], triangles: &[[u32; 3]], aabb: &Aabb, mean_edge: Real) -> Grid {
        let tri_boxes: Vec<Aabb> = triangles
            .iter()
            .map(|t| Aabb::from_points(corners(vertices, t)))
            .collect();
        let size = aabb.size();
        let longest = size.0.iter().copied().fold(0.0, Real::max);
        let mut cell = 3.0 * mean_edge;
        if !(cell > 0.0 && cell.is_finite()) {
            cell = if longest > 0.0 { longest } else { 1.0 };
        }
        let max_cells = (2 * triangles.len()).clamp(1, MAX_GRID_CELLS);
        let dims_for = |cell: Real| -> [usize; 3] {
            let d = |i: usize| ((size[i] / cell).ceil() as usize).clamp(1, 1 << 20);
            [d(0), d(1), d(2)]
        };
        let mut g = Grid {
            origin: aabb.min,
            cell,
            dims: dims_for(cell),
            start: Vec::new(),
            items: Vec::new(),
            tri_boxes,
        };
        loop {
            let cells = g.dims.iter().product::<usize>();
            if cells <= max_cells {
                let entries: usize = g
                    .tri_boxes
                    .iter()
                    .map(|b| {
                        let (lo, hi) = (g.cell_clamped(b.min), g.cell_clamped(b.max));
                        (0..3).map(|i| hi[i] - lo[i] + 1).product::<usize>()
                    })
                    .sum();
                if entries <= MAX_GRID_ENTRIES || cells == 1 {
                    break;
                }
            }
            g.cell *= 1.25;
            g.dims = dims_for(g.cell);
        }
        g.fill();
        g
    }

    /// Counting sort of (cell, triangle) pairs into the CSR arrays.
    fn fill(&mut self) {
        let cells = self.dims.iter().product::<usize>();
        let mut count = vec![0usize; cells + 1];
        let ranges: Vec<([usize; 3], [usize; 3])> = self
            .tri_boxes
            .iter()
            .map(|b| (self.cell_clamped(b.min), self.cell_clamped(b.max)))
            .collect();
        for (lo, hi) in &ranges {
            self.for_range(*lo, *hi, |c| count[c + 1] += 1);
        }
        for c in 0..cells {
            count[c + 1] += count[c];
        }
        let mut items = vec![0u32; count[cells]];
        let mut next = count.clone();
        for (t, (lo, hi)) in ranges.iter().enumerate() {
            self.for_range(*lo, *hi, |c| {
                items[next[c]] = t as u32;
                next[c] += 1;
            });
        }
        self.start = count;
        self.items = items;
    }

    fn index(&self, c: [usize; 3]) -> usize {
        (c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0]
    }

    fn for_range(&self, lo: [usize; 3], hi: [usize; 3], mut f: impl FnMut(usize)) {
        for z in lo[2]..=hi[2] {
            for y in lo[1]..=hi[1] {
                for x in lo[0]..=hi[0] {
                    f(self.index([x, y, z]));
                }
            }
        }
    }

    /// The cell holding `p`, clamped into the grid.
    fn cell_clamped(&self, p: V3) -> [usize; 3] {
        let mut c = [0usize; 3];
        for i in 0..3 {
            let f = ((p[i] - self.origin[i]) / self.cell).floor();
            // NaN and negatives go to 0; `as` saturates large values.
            c[i] = if f > 0.0 {
                (f as usize).min(self.dims[i] - 1)
            } else {
                0
            };
        }
        c
    }

    fn cell_items(&self, c: [usize; 3]) -> &[u32] {
        let i = self.index(c);
        &self.items[self.start[i]..self.start[i + 1]]
    }

    fn cell_box(&self, c: [usize; 3]) -> Aabb {
        let lo = V3::new(
            self.origin[0] + c[0] as Real * self.cell,
            self.origin[1] + c[1] as Real * self.cell,
            self.origin[2] + c[2] as Real * self.cell,
        );
        Aabb {
            min: lo,
            max: lo + V3::new(self.cell, self.cell, self.cell),
        }
    }

    /// Calls `f` on every grid cell whose index differs from `c0` by exactly `k` in the
    /// largest coordinate (a hollow cube of cells, clipped to the grid).
    fn for_ring(&self, c0: [usize; 3], k: usize, mut f: impl FnMut([usize; 3])) {
        let lo = |i: usize| c0[i].saturating_sub(k);
        let hi = |i: usize| (c0[i] + k).min(self.dims[i] - 1);
        let on_ring = |i: usize, v: usize| v.abs_diff(c0[i]) == k;
        for x in lo(0)..=hi(0) {
            for y in lo(1)..=hi(1) {
                if on_ring(0, x) || on_ring(1, y) {
                    for z in lo(2)..=hi(2) {
                        f([x, y, z]);
                    }
                } else {
                    if c0[2] >= k {
                        f([x, y, c0[2] - k]);
                    }
                    if k > 0 && c0[2] + k < self.dims[2] {
                        f([x, y, c0[2] + k]);
                    }
                }
            }
        }
    }

    /// Squared distance from `p` to the nearest cell outside the index cube of half-width `k`
    /// around `c0` (infinite when that cube covers the grid): a lower bound on the distance
    /// to every triangle not yet tested.
    fn unvisited_lower_bound2(&self, p: V3, c0: [usize; 3], k: usize) -> Real {
        let full_lo = self.origin;
        let full_hi = self.origin
            + V3::new(
                self.dims[0] as Real * self.cell,
                self.dims[1] as Real * self.cell,
                self.dims[2] as Real * self.cell,
            );
        let mut best = Real::INFINITY;
        for i in 0..3 {
            if c0[i] > k {
                // Cells 0 .. c0 - k - 1 along axis i.
                let mut slab = Aabb {
                    min: full_lo,
                    max: full_hi,
                };
                slab.max.0[i] = self.origin[i] + (c0[i] - k) as Real * self.cell;
                best = best.min(slab.distance2(p));
            }
            if c0[i] + k + 1 < self.dims[i] {
                let mut slab = Aabb {
                    min: full_lo,
                    max: full_hi,
                };
                slab.min.0[i] = self.origin[i] + (c0[i] + k + 1) as Real * self.cell;
                best = best.min(slab.distance2(p));
            }
        }
        best
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::geom::shape::tests::RandomV3;
    use crate::math::SplitMix64;

    /// An icosahedron subdivided `levels` times, vertices on the unit sphere, outward.
    pub(crate) fn icosphere(levels: usize) -> (Vec<V3>, Vec<[u32; 3]>) {
        let t = (1.0 + 5f64.sqrt()) / 2.0;
        let mut v: Vec<V3> = [
            [-1.0, t, 0.0],
            [1.0, t, 0.0],
            [-1.0, -t, 0.0],
            [1.0, -t, 0.0],
            [0.0, -1.0, t],
            [0.0, 1.0, t],
            [0.0, -1.0, -t],
            [0.0, 1.0, -t],
            [t, 0.0, -1.0],
            [t, 0.0, 1.0],
            [-t, 0.0, -1.0],
            [-t, 0.0, 1.0],
        ]
        .iter()
        .map(|&p| V3(p).normalized())
        .collect();
        let mut f: Vec<[u32; 3]> = vec![
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ];
        for _ in 0..levels {
            let mut mid = std::collections::BTreeMap::new();
            let mut midpoint = |a: u32, b: u32, v: &mut Vec<V3>| -> u32 {
                *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                    v.push(((v[a as usize] + v[b as usize]) * 0.5).normalized());
                    (v.len() - 1) as u32
                })
            };
            let mut next = Vec::with_capacity(f.len() * 4);
            for [a, b, c] in f {
                let ab = midpoint(a, b, &mut v);
                let bc = midpoint(b, c, &mut v);
                let ca = midpoint(c, a, &mut v);
                next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
            }
            f = next;
        }
        (v, f)
    }

    /// Triangulated axis-aligned box, outward.
    pub(crate) fn box_mesh(min: V3, max: V3) -> (Vec<V3>, Vec<[u32; 3]>) {
        let v: Vec<V3> = (0..8)
            .map(|i| {
                V3::new(
                    if i & 1 == 0 { min[0] } else { max[0] },
                    if i & 2 == 0 { min[1] } else { max[1] },
                    if i & 4 == 0 { min[2] } else { max[2] },
                )
            })
            .collect();
        // Quads counter-clockwise seen from outside.
        let quads = [
            [0, 2, 3, 1], // z = min
            [4, 5, 7, 6], // z = max
            [0, 1, 5, 4], // y = min
            [2, 6, 7, 3], // y = max
            [0, 4, 6, 2], // x = min
            [1, 3, 7, 5], // x = max
        ];
        let f = quads
            .iter()
            .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
            .collect();
        (v, f)
    }

    fn brute_unsigned(mesh: &TriMesh, p: V3) -> Real {
        mesh.triangles()
            .iter()
            .map(|t| {
                let [a, b, c] = corners(mesh.vertices(), t);
                (p - closest_on_triangle(p, a, b, c).0).norm()
            })
            .fold(Real::INFINITY, Real::min)
    }

    #[test]
    fn triangle_regions_match_dense_sampling() {
        let mut rng = SplitMix64::new(11);
        for _ in 0..200 {
            let a = rng.v3(-1.0, 1.0);
            let b = rng.v3(-1.0, 1.0);
            let c = rng.v3(-1.0, 1.0);
            let p = rng.v3(-2.0, 2.0);
            let (q, _) = closest_on_triangle(p, a, b, c);
            let d = (p - q).norm();
            // No sample of the triangle is closer than the returned point.
            let n = 40;
            for i in 0..=n {
                for j in 0..=(n - i) {
                    let (u, v) = (i as Real / n as Real, j as Real / n as Real);
                    let s = a + (b - a) * u + (c - a) * v;
                    assert!((p - s).norm() >= d - 1e-12, "{p:?} {a:?} {b:?} {c:?}");
                }
            }
            // The point is on the triangle: barycentric coordinates in [0, 1].
            let n = (b - a).cross(c - a);
            let area = n.norm2();
            let l1 = (c - b).cross(q - b).dot(n) / area;
            let l2 = (a - c).cross(q - c).dot(n) / area;
            assert!(l1 > -1e-9 && l2 > -1e-9 && l1 + l2 < 1.0 + 1e-9);
        }
        // Degenerate triangles: a segment and a point.
        let (q, _) = closest_on_triangle(
            V3::new(0.5, 1.0, 0.0),
            V3::ZERO,
            V3::new(1.0, 0.0, 0.0),
            V3::new(2.0, 0.0, 0.0),
        );
        assert!((q - V3::new(0.5, 0.0, 0.0)).norm() < 1e-15);
        let (q, _) = closest_on_triangle(V3::new(3.0, 1.0, 0.0), V3::ZERO, V3::ZERO, V3::ZERO);
        assert_eq!(q, V3::ZERO);
    }

    #[test]
    fn icosphere_is_between_inscribed_and_circumscribed_spheres() {
        let (v, f) = icosphere(3);
        let mesh = TriMesh::new(v, f).unwrap();
        assert!(mesh.is_closed() && !mesh.orientation_flipped());
        // The polytope holds the ball of radius r_in (nearest face plane) and sits in the unit
        // ball, so |p| − 1 ≤ sdf ≤ |p| − r_in (signed distance decreases under inclusion).
        let r_in = mesh
            .triangles()
            .iter()
            .zip(&mesh.face_normals)
            .map(|(t, n)| mesh.vertices()[t[0] as usize].dot(*n))
            .fold(Real::INFINITY, Real::min);
        assert!(r_in > 0.99 && r_in < 1.0, "{r_in}");
        let mut rng = SplitMix64::new(3);
        for _ in 0..2000 {
            let p = rng.v3(-1.6, 1.6);
            let d = mesh.sdf(p);
            let r = p.norm();
            assert!(
                d >= r - 1.0 - 1e-12 && d <= r - r_in + 1e-12,
                "{p:?}: {d} vs {r}"
            );
        }
    }

    #[test]
    fn icosphere_sign_near_vertices_and_edges() {
        let (v, f) = icosphere(2);
        let mesh = TriMesh::new(v, f).unwrap();
        let mut rng = SplitMix64::new(5);
        // Radial offsets from vertices and edge midpoints of a convex polytope containing the
        // origin: outward is outside, inward is inside.
        let mut probes: Vec<V3> = mesh.vertices().to_vec();
        for t in mesh.triangles() {
            let [a, b, c] = corners(mesh.vertices(), t);
            probes.extend([(a + b) * 0.5, (b + c) * 0.5, (c + a) * 0.5]);
        }
        for base in probes {
            for _ in 0..3 {
                let delta = 10f64.powf(rng.range(-9.0, -2.0));
                let out = mesh.closest(base * (1.0 + delta));
                let inn = mesh.closest(base * (1.0 - delta));
                assert!(out.distance > 0.0, "{base:?} +{delta}: {}", out.distance);
                assert!(inn.distance < 0.0, "{base:?} -{delta}: {}", inn.distance);
                assert!((out.normal.norm() - 1.0).abs() < 1e-12);
                assert!(out.normal.dot(base) > 0.0 && inn.normal.dot(base) > 0.0);
            }
        }
    }

    /// Ray from the origin along `dir` (unit): distance to the first triangle it crosses.
    fn ray_hit(mesh: &TriMesh, dir: V3) -> Real {
        let mut best = Real::INFINITY;
        for t in mesh.triangles() {
            let [a, b, c] = corners(mesh.vertices(), t);
            let (e1, e2) = (b - a, c - a);
            let h = dir.cross(e2);
            let det = e1.dot(h);
            if det.abs() < 1e-300 {
                continue;
            }
            let s = -a;
            let u = s.dot(h) / det;
            let q = s.cross(e1);
            let v = dir.dot(q) / det;
            if u < -1e-12 || v < -1e-12 || u + v > 1.0 + 1e-12 {
                continue;
            }
            let dist = e2.dot(q) / det;
            if dist > 0.0 {
                best = best.min(dist);
            }
        }
        best
    }

    #[test]
    fn star_shaped_nonconvex_mesh_sign_matches_ray_oracle() {
        // A bumpy sphere: concave and convex edges and vertices everywhere.
        let (v, f) = icosphere(2);
        let radius = |p: V3| 1.0 + 0.25 * (3.0 * p[0]).sin() * (2.0 * p[1] + 1.0).cos();
        let v: Vec<V3> = v.iter().map(|&p| p * radius(p)).collect();
        let mesh = TriMesh::new(v, f).unwrap();
        assert!(mesh.is_closed());
        // Star-shaped about the origin: every face sees the origin on its inner side.
        for t in mesh.triangles() {
            let [a, b, c] = corners(mesh.vertices(), t);
            assert!(a.dot(b.cross(c)) > 0.0);
        }
        let mut rng = SplitMix64::new(9);
        let mut checked = 0;
        for _ in 0..1500 {
            let dir = rng.v3(-1.0, 1.0).normalized();
            let hit = ray_hit(&mesh, dir);
            let r = hit * (1.0 + rng.range(-0.3, 0.3));
            if (r - hit).abs() < 1e-9 {
                continue;
            }
            let d = mesh.sdf(dir * r);
            assert_eq!(d < 0.0, r < hit, "dir {dir:?} r {r} hit {hit} sdf {d}");
            checked += 1;
        }
        assert!(checked > 1400);
        // Exactly radial offsets from every vertex and edge midpoint.
        let mut probes: Vec<V3> = mesh.vertices().to_vec();
        for t in mesh.triangles() {
            let [a, b, c] = corners(mesh.vertices(), t);
            probes.extend([(a + b) * 0.5, (b + c) * 0.5]);
        }
        for base in probes {
            for delta in [1e-7, 1e-4, 1e-2] {
                assert!(mesh.sdf(base * (1.0 + delta)) > 0.0, "{base:?} +{delta}");
                assert!(mesh.sdf(base * (1.0 - delta)) < 0.0, "{base:?} -{delta}");
            }
        }
    }

    #[test]
    fn grid_search_equals_brute_force() {
        let (v, f) = icosphere(3);
        let radius = |p: V3| 1.0 + 0.3 * (4.0 * p[2]).sin();
        let v: Vec<V3> = v.iter().map(|&p| p * radius(p)).collect();
        let mesh = TriMesh::new(v, f).unwrap();
        assert!(mesh.grid_dims().iter().product::<usize>() > 8);
        let mut rng = SplitMix64::new(21);
        for i in 0..600 {
            // Near, inside, and far away (up to 20 mesh sizes).
            let scale = [1.5, 0.5, 20.0][i % 3];
            let p = rng.v3(-scale, scale);
            let g = mesh.closest(p);
            let b = mesh.closest_brute_force(p);
            assert_eq!(g.distance.abs(), b.distance.abs(), "{p:?}");
            assert_eq!(g.distance.abs(), brute_unsigned(&mesh, p), "{p:?}");
            assert_eq!(g.distance.signum(), b.distance.signum(), "{p:?}");
            assert!((g.point - b.point).norm() < 1e-9, "{p:?}");
        }
    }

    #[test]
    fn closest_within_agrees_with_closest() {
        let (v, f) = icosphere(3);
        let mesh = TriMesh::new(v, f).unwrap();
        let mut rng = SplitMix64::new(13);
        for _ in 0..500 {
            let p = rng.v3(-2.0, 2.0);
            let full = mesh.closest(p);
            for band in [0.01, 0.1, 0.5] {
                match mesh.closest_within(p, band) {
                    Some(c) => assert_eq!(c, full),
                    None => assert!(full.distance.abs() >= band, "{p:?} {band}"),
                }
            }
        }
    }

    #[test]
    fn closest_point_normal_and_mirror_are_consistent() {
        let (v, f) = icosphere(2);
        let mesh = TriMesh::new(v, f).unwrap();
        let mut rng = SplitMix64::new(8);
        for _ in 0..300 {
            let p = rng.v3(-1.5, 1.5);
            let c = mesh.closest(p);
            assert!(((p - c.point).norm() - c.distance.abs()).abs() < 1e-12);
            assert!((c.normal.norm() - 1.0).abs() < 1e-12);
            // p = point + distance · normal.
            assert!((c.point + c.normal * c.distance - p).norm() < 1e-9);
            assert!(mesh.sdf(c.point).abs() < 1e-12);
            let m = crate::geom::shape::mirror(p, &c);
            assert!((m - c.point + (p - c.point)).norm() < 1e-12);
        }
        // Just off a face's centroid: the image is just off on the other side.
        for (t, tri) in mesh.triangles().iter().enumerate() {
            let [a, b, c] = corners(mesh.vertices(), tri);
            let p = (a + b + c) / 3.0 + mesh.face_normals[t] * 1e-4;
            let cl = mesh.closest(p);
            assert!((cl.distance - 1e-4).abs() < 1e-12);
            let m = crate::geom::shape::mirror(p, &cl);
            assert!((mesh.sdf(m) + 1e-4).abs() < 1e-12, "{p:?}");
        }
    }

    #[test]
    fn inward_facing_closed_mesh_is_flipped() {
        let (v, mut f) = box_mesh(V3::new(0.0, 0.0, 0.0), V3::new(1.0, 2.0, 3.0));
        for t in &mut f {
            t.swap(0, 1);
        }
        let mesh = TriMesh::new(v, f).unwrap();
        assert!(mesh.orientation_flipped() && mesh.is_closed());
        assert!((mesh.volume() - 6.0).abs() < 1e-12);
        assert!((mesh.sdf(V3::new(0.5, 0.5, 0.5)) + 0.5).abs() < 1e-12);
        assert!((mesh.sdf(V3::new(-1.0, 0.5, 0.5)) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn topology_of_open_and_misoriented_meshes() {
        let (v, f) = box_mesh(V3::ZERO, V3::new(1.0, 1.0, 1.0));
        let closed = TriMesh::new(v.clone(), f.clone()).unwrap();
        assert!(closed.is_closed());
        assert_eq!(closed.topology(), Topology::default());

        let open = TriMesh::new(v.clone(), f[2..].to_vec()).unwrap();
        assert!(!open.is_closed());
        assert_eq!(open.topology().boundary_edges, 4);
        // An open mesh is never flipped, and still has a usable local sign.
        assert!(!open.orientation_flipped());
        assert!(open.sdf(V3::new(0.5, 0.5, 0.9)) < 0.0);

        let mut bad = f.clone();
        bad[0].swap(1, 2);
        let m = TriMesh::new(v.clone(), bad).unwrap();
        assert!(!m.is_closed());
        assert_eq!(m.topology().misoriented_edges, 3);

        let mut extra = f;
        extra.push(extra[0]);
        let m = TriMesh::new(v, extra).unwrap();
        assert!(m.topology().nonmanifold_edges > 0 && !m.is_closed());
    }

    #[test]
    fn construction_errors() {
        let (v, f) = box_mesh(V3::ZERO, V3::new(1.0, 1.0, 1.0));
        assert_eq!(
            TriMesh::new(v.clone(), vec![]).unwrap_err(),
            MeshError::NoTriangles { vertices: 8 }
        );
        let mut f2 = f.clone();
        f2[3][1] = 8;
        let e = TriMesh::new(v.clone(), f2).unwrap_err();
        assert_eq!(
            e.to_string(),
            "triangle 3: vertex index 8 out of range (8 vertices)"
        );
        let mut v2 = v;
        v2[5].0[1] = Real::NAN;
        let e = TriMesh::new(v2, f).unwrap_err();
        assert_eq!(e.to_string(), "vertex 5: not finite (1, NaN, 1)");
    }

    #[test]
    fn flat_and_tiny_meshes_do_not_break_the_grid() {
        // A single triangle in the z = 0 plane (zero extent along z).
        let v = vec![V3::ZERO, V3::new(1.0, 0.0, 0.0), V3::new(0.0, 1.0, 0.0)];
        let mesh = TriMesh::new(v, vec![[0, 1, 2]]).unwrap();
        let c = mesh.closest(V3::new(0.2, 0.2, -0.5));
        assert!((c.distance + 0.5).abs() < 1e-15);
        assert!((c.point - V3::new(0.2, 0.2, 0.0)).norm() < 1e-15);
        // All three vertices equal: a point.
        let mesh = TriMesh::new(vec![V3::new(1.0, 1.0, 1.0); 3], vec![[0, 1, 2]]).unwrap();
        let c = mesh.closest(V3::new(1.0, 1.0, 3.0));
        assert!((c.distance.abs() - 2.0).abs() < 1e-15);
        assert!((c.normal.norm() - 1.0).abs() < 1e-12);
        // Queries at infinity or NaN do not panic; NaN gives NaN.
        assert!(mesh.closest(V3::new(1.0, 0.0, Real::NAN)).distance.is_nan());
        assert!(mesh
            .closest_brute_force(V3::new(Real::NAN, 0.0, 0.0))
            .distance
            .is_nan());
        let _ = mesh.closest(V3::new(Real::INFINITY, 0.0, 0.0));
    }
}
