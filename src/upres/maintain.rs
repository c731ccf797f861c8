//! Point insertion and deletion, thesis §2.3.4 (last paragraph), and the culling of points
//! that no longer belong to the surface (below).
//!
//! Deletion: of two points closer than `delete_dist` (paper 3/4·λf), the more recently
//! created one goes (larger serial number; ties by index). All decisions are made against
//! the same snapshot, so a chain a–b–c of close points can lose both b and c; the next
//! iteration's insertion refills any hole. Points with no coarse particle within 2R, with
//! band level outside the allowed range, or outside the walls / inside an obstacle are
//! deleted too (the caller passes that mask).
//!
//! Insertion (Poisson-disk style): each point proposes a candidate at distance λf along its
//! tangent push direction (Eq. 2.12's direction away from its neighbours); the candidate is
//! accepted when no existing point lies within λf of it and, once the band projection
//! (Eq. 2.9) has placed it, none within the deletion distance of where it lands (a
//! candidate the band cannot hold is dropped). Candidates are then accepted in index order
//! against each other, so two points never fill the same hole twice.

use crate::geom::V3;
use crate::math::Real;
use crate::spatial::Grid;

/// Indices of the real points to keep after deletion. `grid` is over the extended set
/// (ghosts beyond `n_real` are ignored here), `cull[i]` marks points deleted for other reasons.
pub fn survivors(
    grid: &Grid,
    n_real: usize,
    serial: &[u64],
    cull: &[bool],
    delete_dist: Real,
) -> Vec<u32> {
    use rayon::prelude::*;
    let pos = grid.points();
    (0..n_real as u32)
        .into_par_iter()
        .filter(|&i| {
            let i = i as usize;
            if cull[i] {
                return false;
            }
            let older_close = grid.any_within(pos[i], delete_dist, |j, _| {
                j < n_real && j != i && !cull[j] && (serial[j], j) < (serial[i], i)
            });
            !older_close
        })
        .collect()
}

/// The two distances of insertion: the test sphere's radius and offset λf, and the
/// deletion distance a placed candidate must keep from every point.
#[derive(Clone, Copy, Debug)]
pub struct Spacing {
    pub lambda_f: Real,
    pub delete_dist: Real,
}

/// New points: `(parent, position)` in acceptance order. Each current real point `k`
/// proposes `x + λf·d` with `d` its normalised tangent push `push[k]` (zero: `fallback(k)`,
/// a unit tangent); a candidate with no other point within λf is moved where `place(k, ·)`
/// puts it (the band projection; `None`: it cannot be held and is dropped), tested again there
/// at the deletion distance,
/// then candidates are accepted in order against each other. Testing the placed position
/// keeps a candidate that the projection would move next to an existing point (at a
/// curved rim the tangent plane leaves the band) from being inserted only to be deleted by
/// the next iteration's deletion, a churn of points that never settles.
///
/// `grid` is over an extended set (reals, then ghosts) that may still hold points deleted
/// since it was built: `parents[k]` is the grid index of current point `k` (increasing),
/// `alive[j]` whether grid entry `j` still exists (`None`: all do). The answers are those of
/// a grid rebuilt from the current points, the same points at the same positions (tested),
/// with parents as current indices.
pub fn insertions_among(
    grid: &Grid,
    parents: &[u32],
    alive: Option<&[bool]>,
    push: &[V3],
    fallback: impl Fn(usize) -> V3 + Sync,
    place: impl Fn(usize, V3) -> Option<V3> + Sync,
    spacing: Spacing,
) -> Vec<(u32, V3)> {
    let Spacing {
        lambda_f,
        delete_dist,
    } = spacing;
    use rayon::prelude::*;
    let pos = grid.points();
    let cand: Vec<(u32, V3)> = (0..parents.len())
        .into_par_iter()
        .filter_map(|k| {
            let i = parents[k] as usize;
            let d = push[k].normalized();
            let d = if d == V3::ZERO { fallback(k) } else { d };
            if d == V3::ZERO {
                return None;
            }
            let occupied =
                |c: V3, r: Real| grid.any_within(c, r, |j, _| j != i && alive.is_none_or(|a| a[j]));
            let c = pos[i] + d * lambda_f;
            if occupied(c, lambda_f) {
                return None;
            }
            let c = place(k, c)?;
            (!occupied(c, delete_dist)).then_some((k as u32, c))
        })
        .collect();
    if cand.is_empty() {
        return cand;
    }
    let cpos: Vec<V3> = cand.iter().map(|c| c.1).collect();
    let cgrid = Grid::build(&cpos, lambda_f);
    let mut accepted = vec![false; cand.len()];
    let mut out = Vec::new();
    for k in 0..cand.len() {
        let clash = cgrid.any_within(cpos[k], lambda_f, |m, _| m < k && accepted[m]);
        if !clash {
            accepted[k] = true;
            out.push(cand[k]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spacing(lambda_f: Real) -> Spacing {
        Spacing {
            lambda_f,
            delete_dist: 0.75 * lambda_f,
        }
    }

    #[test]
    fn the_newer_of_two_close_points_is_deleted() {
        let pos = [V3::ZERO, V3::new(0.05, 0.0, 0.0), V3::new(1.0, 0.0, 0.0)];
        let g = Grid::build(&pos, 0.1);
        let keep = survivors(&g, 3, &[7, 3, 1], &[false; 3], 0.075);
        assert_eq!(keep, vec![1, 2]);
        let keep = survivors(&g, 3, &[7, 3, 1], &[false, false, true], 0.075);
        assert_eq!(keep, vec![1]);
    }

    #[test]
    fn a_hole_is_filled_once() {
        // Two points facing each other across a gap of 3λf, both pushing into it: the
        // candidates are 1λf from each other, so only the first is accepted.
        let lf = 0.1;
        let pos = [V3::ZERO, V3::new(0.3, 0.0, 0.0)];
        let g = Grid::build(&pos, lf);
        let push = [V3::new(1.0, 0.0, 0.0), V3::new(-1.0, 0.0, 0.0)];
        let ins = insertions_among(
            &g,
            &[0, 1],
            None,
            &push,
            |_| V3::ZERO,
            |_, c| Some(c),
            spacing(lf),
        );
        assert_eq!(ins.len(), 1);
        assert_eq!(ins[0].0, 0);
        assert!((ins[0].1 - V3::new(0.1, 0.0, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn a_candidate_is_tested_where_placement_puts_it() {
        // One point pushing +x into free space: the candidate at 1λf is free. Placed onto
        // a second point's doorstep (0.5λf from it, inside the deletion distance) it is
        // refused; placed 0.8λf away it is kept there; dropped by placement it is not made.
        let lf = 0.1;
        let pos = [V3::ZERO, V3::new(0.1, 0.15, 0.0)];
        let g = Grid::build(&pos, lf);
        let push = [V3::new(1.0, 0.0, 0.0), V3::new(0.0, 1.0, 0.0)];
        let run = |place: &(dyn Fn(usize, V3) -> Option<V3> + Sync)| {
            insertions_among(&g, &[0, 1], None, &push, |_| V3::ZERO, place, spacing(lf))
        };
        let near_b = V3::new(0.1, 0.1, 0.0);
        let ok = V3::new(0.1, 0.07, 0.0);
        let only_first = |k: usize, c: V3, to: V3| if k == 0 { Some(to) } else { Some(c) };
        assert_eq!(run(&|_, c| Some(c)).len(), 2);
        let refused = run(&|k, c| only_first(k, c, near_b));
        assert_eq!(refused.iter().map(|e| e.0).collect::<Vec<_>>(), vec![1]);
        let kept = run(&|k, c| only_first(k, c, ok));
        assert_eq!(kept[0], (0, ok));
        assert!(run(&|k, c| (k != 0).then_some(c)).iter().all(|e| e.0 != 0));
    }

    #[test]
    fn a_masked_grid_answers_as_a_grid_rebuilt_from_the_survivors() {
        // A jittered sheet with ghosts mirrored across z = 0: delete every third point,
        // then compare insertion on the old grid through the survivor mask with insertion
        // on the survivors' own extended set.
        use crate::upres::ghost::{Extended, Walls};
        let lf = 0.1;
        let pos: Vec<V3> = (0..400)
            .map(|i| {
                let (a, b) = ((i % 20) as Real, (i / 20) as Real);
                let j = ((i * 37 % 11) as Real - 5.0) * 0.004;
                V3::new(
                    a * lf * 1.1 + j,
                    b * lf * 0.9 - j,
                    0.03 + 0.02 * (a * 0.7).sin(),
                )
            })
            .collect();
        let push: Vec<V3> = (0..400)
            .map(|i| V3::new((i as Real * 0.3).cos(), (i as Real * 0.3).sin(), 0.0))
            .collect();
        let walls = Walls {
            min: [-1.0, -1.0, 0.0],
            max: [10.0, 10.0, 10.0],
        };
        let ext = Extended::build(&pos, &[&walls], 2.0 * lf);
        assert!(ext.pos.len() > ext.n_real, "the case needs ghosts");
        let keep: Vec<u32> = (0..400u32).filter(|i| i % 3 != 1).collect();
        let alive = ext.alive(&keep);
        let kept_push: Vec<V3> = keep.iter().map(|&k| push[k as usize]).collect();
        let grid = Grid::build(&ext.pos, lf);
        let masked = insertions_among(
            &grid,
            &keep,
            Some(&alive),
            &kept_push,
            |_| V3::ZERO,
            |_, c| Some(c),
            spacing(lf),
        );
        let survivors: Vec<V3> = keep.iter().map(|&k| pos[k as usize]).collect();
        let ext2 = Extended::build(&survivors, &[&walls], 2.0 * lf);
        let grid2 = Grid::build(&ext2.pos, lf);
        let all: Vec<u32> = (0..survivors.len() as u32).collect();
        let rebuilt = insertions_among(
            &grid2,
            &all,
            None,
            &kept_push,
            |_| V3::ZERO,
            |_, c| Some(c),
            spacing(lf),
        );
        assert!(!rebuilt.is_empty() && rebuilt.len() < survivors.len());
        assert_eq!(masked, rebuilt);
    }
}
