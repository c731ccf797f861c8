//! The fine surface point set and its per-frame maintenance, thesis §2.3 (Figure 2.2, left
//! half): advection (Eq. 2.4) → band constraint (Eq. 2.9) → maintenance iterations of
//! normals (Algorithm 2.1), normal regularisation (Eqs. 2.10–2.11), tangent regularisation
//! (Eq. 2.12) and insertion/deletion, with ghost points at boundaries (§2.3.5).
//!
//! [`Surface`] owns positions, normals and a creation serial per point. Maintenance changes
//! the point count; it returns, for every point after the call, the index of the point
//! before the call it descends from (itself, or the parent of an inserted point), so
//! per-point data held elsewhere (waves) follows with [`remap`].

use std::time::Instant;

use rayon::prelude::*;

use super::band::{Band, Near};
use super::ghost::{Extended, Mirror};
use super::kernel::surface_weights_capped;
use super::{advect, init, maintain, normals, regularise};
use crate::geom::V3;
use crate::math::Real;
use crate::spatial::{Grid, Neighbours};

/// Parameters of surface construction and maintenance (lengths in the input's units).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceParams {
    /// Fine spacing λf.
    pub lambda_f: Real,
    /// Advection kernel radius (paper 2λc).
    pub advect_radius: Real,
    /// Divide each coarse particle's advection weight by its density (Eqs. 2.2–2.3, paper);
    /// false = the reference implementation's plain triangular weights.
    pub advect_density: bool,
    /// Largest coarse displacement per advection sub-step (`None`: one step per frame).
    pub advect_step: Option<Real>,
    /// Convergence-based early stop of [`Surface::maintain`]: after an iteration in which
    /// no point moved farther than this (band projection, both regularisation steps) and no
    /// point was inserted or deleted, the remaining iterations are skipped (`None`: always
    /// run them all, as the paper and the reference implementation).
    pub converge: Option<Real>,
    /// Normal/normal-regularisation radius (paper λc; reference 0.75λc).
    pub normal_radius: Real,
    /// Tangent regularisation radius (paper λf; reference 2.1λf).
    pub tangent_radius: Real,
    /// Deletion distance (paper 0.75λf; reference 0.67λf).
    pub delete_dist: Real,
    /// Factor on the normal step of Eq. 2.11 (paper 1; reference 0.75).
    pub normal_factor: Real,
    /// Tangent step of Eq. 2.12 in units of λf (paper 0.5; reference 0.25).
    pub tangent_factor: Real,
    /// Allowed band levels; points outside are deleted (reference [−0.2, 1.2]).
    pub level_range: (Real, Real),
    /// Seed of the initial sphere sampling.
    pub seed: u64,
    /// Cap on the neighbours used in λc-radius rows (a representative subset, §2.5); `None` = all.
    pub max_neighbours: Option<usize>,
}

/// What one call to [`Surface::maintain`] did.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct MaintenanceStats {
    pub iterations: usize,
    pub inserted: usize,
    pub deleted: usize,
    /// Of `deleted`: outside the band's levels, or excluded by a wall or obstacle.
    pub deleted_band: usize,
    /// Of `deleted`: the newer of two points closer than the deletion distance.
    pub deleted_close: usize,
    pub ghosts: usize,
    pub seconds: Real,
    /// Seconds per sub-stage: band evaluation/projection, normals (incl. λc neighbourhoods),
    /// normal step, tangent step, deletion, insertion.
    pub stage_seconds: [Real; 6],
}

/// Normals, curvature rows and ghosts at the final positions of a frame.
#[derive(Clone, Debug, Default)]
pub struct Frame {
    /// Extended set (reals + ghosts) at the final positions.
    pub ext: Extended,
    /// Normals of the extended set.
    pub normals: Vec<V3>,
}

/// The fine surface.
#[derive(Clone, Debug, Default)]
pub struct Surface {
    pub pos: Vec<V3>,
    pub normal: Vec<V3>,
    /// Creation order: the larger, the more recent (deletion removes the newer of two).
    pub serial: Vec<u64>,
    pub next_serial: u64,
    /// Band gradient directions left by [`Surface::maintain`], each with the position it
    /// was evaluated at; [`Surface::compute_normals`] reuses an entry only while the point
    /// is still exactly there (a cache: not part of the state, not compared).
    band_dir: Vec<(V3, V3)>,
    /// [`Band::id`] of the band `band_dir` was evaluated on.
    band_id: Option<u64>,
}

impl PartialEq for Surface {
    fn eq(&self, o: &Self) -> bool {
        self.pos == o.pos
            && self.normal == o.normal
            && self.serial == o.serial
            && self.next_serial == o.next_serial
    }
}

/// Margin of the per-point coarse candidate lists of [`Surface::maintain`], in band radii.
const NEAR_MARGIN: Real = 0.15;

/// `out[k] = v[src[k]]`.
pub fn remap<T: Copy + Send + Sync>(v: &[T], src: &[u32]) -> Vec<T> {
    src.iter().map(|&s| v[s as usize]).collect()
}

/// λ-radius weight rows of the real points over the extended set.
fn rows(ext: &Extended, radius: Real, cap: Option<usize>) -> (Grid, Neighbours) {
    let grid = Grid::build(&ext.pos, radius);
    let nb = surface_weights_capped(&grid, radius, ext.n_real, cap);
    (grid, nb)
}

/// A representative subset of at most `k` neighbours per row: every ⌈n/k⌉-th entry of the
/// row sorted by index (which follows creation order and is spatially uncorrelated), with
/// the weights renormalised. §2.5 names the λc neighbourhoods as the bottleneck. The
/// maintenance loop takes the same subset inside the row pass
/// ([`super::kernel::surface_weights_capped`]); this two-pass form is its reference.
pub fn subset(nb: &Neighbours, k: usize) -> Neighbours {
    let k = k.max(1);
    let rows: Vec<Vec<(u32, Real)>> = (0..nb.len())
        .into_par_iter()
        .map(|i| {
            let n = nb.count(i);
            let stride = n.div_ceil(k).max(1);
            let mut full: Vec<(u32, Real)> = nb.row(i).map(|(j, w)| (j as u32, w)).collect();
            full.sort_unstable_by_key(|e| e.0);
            let mut row: Vec<(u32, Real)> = full.into_iter().step_by(stride).collect();
            let s: Real = row.iter().map(|e| e.1).sum();
            if s > 0.0 {
                row.iter_mut().for_each(|e| e.1 /= s);
            }
            row
        })
        .collect();
    Neighbours::from_rows(rows)
}

/// One band evaluation of a point (Eq. 2.9): where it lands, the level and outward gradient
/// direction the cull and Algorithm 2.1 use, and whether it is outside the domain.
#[derive(Clone, Copy, Debug)]
struct Constrained {
    pos: V3,
    level: Real,
    direction: V3,
    /// Where `level` and `direction` were evaluated (`x`, or `pos` when evaluated again).
    at: V3,
    outside: bool,
}

impl Constrained {
    fn kept(&self, lo: Real, hi: Real) -> bool {
        self.level >= lo && self.level <= hi && !self.outside
    }
}

/// Which level [`constrain`] reports for a projected point.
#[derive(Clone, Copy, Debug)]
enum Recheck {
    /// The level before projection (the projected point still moves).
    Never,
    /// The level after projection, evaluated again only where the level before projection
    /// is outside `[lo, hi]` (elsewhere the projection only moves the point toward [0, 1],
    /// so it is kept either way; its direction is the one before projection).
    Outside(Real, Real),
    /// Level and direction after projection, for every projected point.
    Always,
}

/// Projects `x` onto the band when its level is outside [0, 1] (Eq. 2.9), with `eval` the
/// band's level and direction at a position; `recheck` says which level is reported.
fn constrain(
    band: &Band,
    x: V3,
    mut eval: impl FnMut(V3) -> (Real, V3),
    recheck: Recheck,
    bounds: &[&dyn Mirror],
) -> Constrained {
    let (l, g) = eval(x);
    let w = band.params().outer - band.params().inner;
    let out = |y: V3| bounds.iter().any(|b| b.excludes(y));
    let y = if l < 0.0 {
        x - g * (w * l)
    } else if l > 1.0 && l.is_finite() {
        x - g * (w * (l - 1.0))
    } else {
        return Constrained {
            pos: x,
            level: l,
            direction: g,
            at: x,
            outside: out(x),
        };
    };
    let again = match recheck {
        Recheck::Never => false,
        Recheck::Outside(lo, hi) => !(lo..=hi).contains(&l),
        Recheck::Always => true,
    };
    let ((level, direction), at) = if again { (eval(y), y) } else { ((l, g), x) };
    let tested = if matches!(recheck, Recheck::Never) {
        x
    } else {
        y
    };
    Constrained {
        pos: y,
        level,
        direction,
        at,
        outside: out(tested),
    }
}

impl Surface {
    /// Initial points around `coarse` (§2.3.2), before any maintenance.
    pub fn seeded(band: &Band, p: &SurfaceParams) -> Self {
        let bp = band.params();
        let pos = init::initial_points(band.grid(), bp.outer, p.lambda_f, p.seed);
        let n = pos.len();
        Surface {
            normal: vec![V3::ZERO; n],
            serial: (0..n as u64).collect(),
            next_serial: n as u64,
            pos,
            band_dir: Vec::new(),
            band_id: None,
        }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.pos.len()
    }

    /// Whether the surface has no points.
    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    /// Eq. 2.4 with the previous frame's coarse particles and their displacements.
    pub fn advect(&mut self, coarse_prev: &[V3], disp: &[Option<V3>], p: &SurfaceParams) {
        advect::advect(
            &mut self.pos,
            coarse_prev,
            disp,
            p.advect_radius,
            p.advect_density,
            p.advect_step,
        );
    }

    fn keep(&mut self, src: &[u32]) {
        self.pos = remap(&self.pos, src);
        self.normal = remap(&self.normal, src);
        self.serial = remap(&self.serial, src);
    }

    /// Normals (Algorithm 2.1) of the current positions, with the extended set used.
    pub fn compute_normals(
        &self,
        band: &Band,
        bounds: &[&dyn Mirror],
        p: &SurfaceParams,
    ) -> (Frame, Neighbours) {
        // The band gradient at each point; maintenance leaves it for the final positions.
        let cached = self.band_id == Some(band.id()) && self.band_dir.len() == self.pos.len();
        let init: Vec<V3> = self
            .pos
            .par_iter()
            .enumerate()
            .map(|(i, &x)| match self.band_dir.get(i) {
                Some(&(at, g)) if cached && at == x => g,
                _ => band.level_and_direction(x).1,
            })
            .collect();
        self.normals_from(&init, bounds, p)
    }

    /// Algorithm 2.1 from given initial directions (the band gradient at each point).
    fn normals_from(
        &self,
        init: &[V3],
        bounds: &[&dyn Mirror],
        p: &SurfaceParams,
    ) -> (Frame, Neighbours) {
        let reach = p.normal_radius.max(2.0 * p.tangent_radius);
        let ext = Extended::build(&self.pos, bounds, reach);
        let (_, nb) = rows(&ext, p.normal_radius, p.max_neighbours);
        let fit = normals::plane_fit(&ext.pos, init, &nb);
        let avg = normals::average(&ext.directions(&fit), &nb);
        let normals = ext.directions(&avg);
        (Frame { ext, normals }, nb)
    }

    /// `iterations` maintenance iterations against `band`; returns the ancestry map
    /// (see module docs) and statistics. Leaves `self.normal` current.
    pub fn maintain(
        &mut self,
        band: &Band,
        bounds: &[&dyn Mirror],
        p: &SurfaceParams,
        iterations: usize,
    ) -> (Vec<u32>, MaintenanceStats) {
        let t0 = Instant::now();
        self.band_dir.clear();
        self.band_id = Some(band.id());
        let mut ancestry: Vec<u32> = (0..self.len() as u32).collect();
        let mut stats = MaintenanceStats::default();
        let reach = p.normal_radius.max(2.0 * p.tangent_radius);
        let (lo, hi) = p.level_range;
        // Per point, the coarse particles near it (band radius + margin), reused by every
        // band evaluation of this call until the point has moved about the margin: the
        // evaluations are bit-identical to fresh grid queries.
        // The margin (0.15 of the band radius) was the fastest of 0.1 / 0.15 / 0.3 on
        // double_drop (docs/BENCHMARKS.md).
        let margin = NEAR_MARGIN * band.params().radius;
        let mut near: Vec<Near> = vec![Near::default(); self.len()];
        let take = |near: &mut Vec<Near>, keep: &[u32]| -> Vec<Near> {
            keep.iter()
                .map(|&k| std::mem::take(&mut near[k as usize]))
                .collect()
        };
        let mut clock = Instant::now();
        let mut lap = |k: usize, st: &mut MaintenanceStats| {
            st.stage_seconds[k] += clock.elapsed().as_secs_f64();
            clock = Instant::now();
        };
        for it in 0..iterations {
            stats.iterations += 1;
            // Where each point started the iteration (only for the early stop).
            let mut start = p.converge.map(|_| self.pos.clone());
            let changed = stats.inserted + stats.deleted;
            // One band evaluation per iteration: project the points outside the band
            // (Eq. 2.9), cull those whose level is outside the allowed range (or with no
            // coarse particle in reach, level +∞) or that left the domain, and keep the
            // gradient as Algorithm 2.1's start. The first evaluation after advection culls
            // on the advected level (the flow left those points); later ones cull on the
            // level after projection (regularisation and insertion moved those points, and
            // Eq. 2.9 is what brings them back).
            let recheck = if it == 0 {
                Recheck::Never
            } else {
                Recheck::Outside(lo, hi)
            };
            let eval: Vec<Constrained> = self
                .pos
                .par_iter()
                .zip(near.par_iter_mut())
                .map(|(&x, c)| {
                    constrain(
                        band,
                        x,
                        |y| band.level_and_direction_near(y, c, margin),
                        recheck,
                        bounds,
                    )
                })
                .collect();
            let keep: Vec<u32> = (0..self.len() as u32)
                .filter(|&i| eval[i as usize].kept(lo, hi))
                .collect();
            stats.deleted += self.len() - keep.len();
            stats.deleted_band += self.len() - keep.len();
            self.keep(&keep);
            near = take(&mut near, &keep);
            start = start.map(|s| remap(&s, &keep));
            ancestry = remap(&ancestry, &keep);
            let init: Vec<V3> = keep.iter().map(|&k| eval[k as usize].direction).collect();
            self.pos = keep.iter().map(|&k| eval[k as usize].pos).collect();
            lap(0, &mut stats);
            // Normals (Algorithm 2.1) and the normal step (Eqs. 2.10–2.11).
            let (frame, nb_c) = self.normals_from(&init, bounds, p);
            self.normal = frame.normals[..self.len()].to_vec();
            stats.ghosts = frame.ext.pos.len() - frame.ext.n_real;
            lap(1, &mut stats);
            self.pos.par_iter_mut().enumerate().for_each(|(i, x)| {
                let d = regularise::normal_displacement(i, &frame.ext.pos, &frame.normals, &nb_c);
                *x += d * p.normal_factor;
            });
            drop(nb_c);
            lap(2, &mut stats);
            // Tangent step (Eq. 2.12).
            let ext = Extended::build(&self.pos, bounds, reach);
            let (_, nb_f) = rows(&ext, p.tangent_radius, None);
            let step = p.tangent_factor * p.lambda_f;
            let push: Vec<V3> = self
                .pos
                .par_iter_mut()
                .enumerate()
                .map(|(i, x)| {
                    let d = regularise::tangent_push_at(i, &ext.pos, &self.normal, &nb_f);
                    *x += d * step;
                    d
                })
                .collect();
            lap(3, &mut stats);
            // Deletion of the newer of two close points.
            let ext = Extended::build(&self.pos, bounds, reach);
            let grid = Grid::build(&ext.pos, p.delete_dist.max(p.lambda_f));
            let cull = vec![false; self.len()];
            let keep = maintain::survivors(&grid, ext.n_real, &self.serial, &cull, p.delete_dist);
            let deleted = self.len() - keep.len();
            stats.deleted += deleted;
            stats.deleted_close += deleted;
            // Entries of this grid that survive (reals, and the ghosts of surviving reals):
            // insertion below searches it instead of a grid rebuilt from the survivors
            // (the same points at the same positions, so the same answers).
            let alive = (deleted > 0).then(|| ext.alive(&keep));
            self.keep(&keep);
            near = take(&mut near, &keep);
            start = start.map(|s| remap(&s, &keep));
            ancestry = remap(&ancestry, &keep);
            lap(4, &mut stats);
            // Insertion along the tangent push of the tangent step (the paper: "as it was
            // computed in the previous tangent regularization step"), for the survivors.
            let push = remap(&push, &keep);
            let normal = &self.normal;
            // Candidates are evaluated through their parent's coarse candidates (they are
            // λf from it), without changing that cache.
            let parents_near = &near;
            let place = |k: usize, c: V3| {
                let seen = &parents_near[k];
                let e = constrain(
                    band,
                    c,
                    |y| band.level_and_direction_seen(y, seen, margin),
                    Recheck::Outside(lo, hi),
                    bounds,
                );
                e.kept(lo, hi).then_some(e.pos)
            };
            let new = maintain::insertions_among(
                &grid,
                &keep,
                alive.as_deref(),
                &push,
                |k| normal[k].tangent_frame().0,
                place,
                maintain::Spacing {
                    lambda_f: p.lambda_f,
                    delete_dist: p.delete_dist,
                },
            );
            stats.inserted += new.len();
            for (parent, c) in new {
                self.pos.push(c);
                self.normal.push(self.normal[parent as usize]);
                self.serial.push(self.next_serial);
                self.next_serial += 1;
                ancestry.push(ancestry[parent as usize]);
                near.push(Near::default());
            }
            lap(5, &mut stats);
            if let (Some(eps), Some(start)) = (p.converge, &start) {
                let still = stats.inserted + stats.deleted == changed
                    && start
                        .par_iter()
                        .zip(&self.pos[..start.len()])
                        .all(|(&a, &b)| (b - a).norm2() <= eps * eps);
                if still {
                    break;
                }
            }
        }
        // Final constraint: the last iteration's steps moved the points, so project them
        // and cull on the level after projection; points out of reach of the band (no
        // gradient to project along) or out of the domain are dropped too, so every output
        // point has a band normal, which Algorithm 2.1 of the output normals starts from.
        let eval: Vec<Constrained> = self
            .pos
            .par_iter()
            .zip(near.par_iter_mut())
            .map(|(&x, c)| {
                constrain(
                    band,
                    x,
                    |y| band.level_and_direction_near(y, c, margin),
                    if iterations > 0 {
                        Recheck::Always
                    } else {
                        Recheck::Never
                    },
                    bounds,
                )
            })
            .collect();
        let keep: Vec<u32> = (0..self.len() as u32)
            .filter(|&i| {
                let e = &eval[i as usize];
                e.kept(lo, hi) && e.direction != V3::ZERO
            })
            .collect();
        stats.deleted += self.len() - keep.len();
        stats.deleted_band += self.len() - keep.len();
        self.keep(&keep);
        ancestry = remap(&ancestry, &keep);
        let eval = remap(&eval, &keep);
        self.pos = eval.iter().map(|e| e.pos).collect();
        // The gradients by where they were evaluated: `compute_normals` reuses one only for
        // a point still there.
        self.band_dir = eval.iter().map(|e| (e.at, e.direction)).collect();
        lap(0, &mut stats);
        stats.seconds = t0.elapsed().as_secs_f64();
        (ancestry, stats)
    }
}
