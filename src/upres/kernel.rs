//! Density-normalised triangular weights, thesis §2.3.1, Eqs. 2.1–2.3.
//!
//! `K_i^δ(x_j) = 1 − |x_i − x_j|/δ` inside radius δ (Eq. 2.1); the local density
//! `ρ_j^δ = Σ_k K_j^δ(x_k)` (Eq. 2.2, the point itself included, so ρ ≥ 1); the weight
//! `w_i^δ(x_j) = K_i^δ(x_j)/ρ_j^δ`, normalised over the neighbourhood to
//! `W_i^δ(x_j) = w_i^δ(x_j) / Σ_k w_i^δ(x_k)` (Eq. 2.3).
//!
//! Surface neighbourhoods exclude the point itself (`j ≠ i`): every operator built on them
//! (Eqs. 2.11–2.13, 2.15) sums differences `x_i − x_j` or `h_j − h_i`, whose self term is zero,
//! so including it would only shrink the operator by the self weight. A row with no
//! neighbour is empty (its operators are zero).

use rayon::prelude::*;

use crate::geom::V3;
use crate::math::Real;
use crate::spatial::{Grid, Neighbours};

/// The triangular kernel of Eq. 2.1 at distance `d` for radius `delta`.
pub fn tri(d: Real, delta: Real) -> Real {
    if d < delta {
        1.0 - d / delta
    } else {
        0.0
    }
}

/// Local densities `ρ_j^δ` of Eq. 2.2 for every point of `grid` (self included).
pub fn densities(grid: &Grid, delta: Real) -> Vec<Real> {
    grid.points()
        .par_iter()
        .map(|&p| {
            let mut rho = 0.0;
            grid.for_each_within(p, delta, |_, d2| rho += tri(d2.sqrt(), delta));
            rho
        })
        .collect()
}

/// Weights `W_i^δ(x_j)` (Eq. 2.3) from each `query` point to the points of `grid`, whose
/// densities are `rho` (Eq. 2.2, same δ). `exclude_self` drops `j == i` (for surface rows,
/// where `query` is the grid's own point set).
pub fn weights(
    query: &[V3],
    grid: &Grid,
    rho: &[Real],
    delta: Real,
    exclude_self: bool,
) -> Neighbours {
    let rows: Vec<Vec<(u32, Real)>> = query
        .par_iter()
        .enumerate()
        .map(|(i, &p)| {
            let mut row: Vec<(u32, Real)> = Vec::new();
            grid.for_each_within(p, delta, |j, d2| {
                if !(exclude_self && j == i) {
                    let k = tri(d2.sqrt(), delta);
                    if k > 0.0 {
                        row.push((j as u32, k / rho[j]));
                    }
                }
            });
            row.sort_unstable_by_key(|e| e.0);
            let s: Real = row.iter().map(|e| e.1).sum();
            if s > 0.0 {
                for e in &mut row {
                    e.1 /= s;
                }
            }
            row
        })
        .collect();
    Neighbours::from_rows(rows)
}

/// Surface neighbourhoods of radius `delta` on the grid's own points (self excluded).
pub fn surface_weights(grid: &Grid, delta: Real) -> Neighbours {
    surface_weights_first(grid, delta, grid.points().len())
}

/// Rows of the first `rows` points of the grid over all its points (self excluded), in one
/// grid traversal: the kernel values of each requested point's neighbourhood are gathered
/// once, give its density of Eq. 2.2 (the other points' densities are computed only for
/// those some requested row contains), and are then normalised into Eq. 2.3.
/// Equal to [`weights`] with [`densities`] (tested).
pub fn surface_weights_first(grid: &Grid, delta: Real, rows: usize) -> Neighbours {
    surface_weights_capped(grid, delta, rows, None)
}

/// [`surface_weights_first`] keeping at most `cap` neighbours per row, the representative
/// subset of §2.5 taken inside the same pass: every ⌈n/cap⌉-th entry of the index-sorted
/// row (densities still from the full neighbourhoods), normalised over the kept entries.
/// Equal to [`crate::upres::surface::subset`] of the full rows up to rounding (tested),
/// without its second pass and copy.
pub fn surface_weights_capped(
    grid: &Grid,
    delta: Real,
    rows: usize,
    cap: Option<usize>,
) -> Neighbours {
    // Points are processed in fixed chunks, each gathering its rows into one flat buffer
    // (no allocation per point); chunk order, and so the output, is independent of threads.
    const CHUNK: usize = 256;
    let pts = grid.points();
    let n = pts.len();
    let rows = rows.min(n);
    // Rows are gathered for the requested points only; the points beyond them (ghosts)
    // enter only through their densities, computed only for a ghost with a requested point
    // within δ (a ghost deeper than δ behind its wall is in no row).
    let row_chunks = rows.div_ceil(CHUNK);
    let n_chunks = row_chunks + (n - rows).div_ceil(CHUNK);
    // Per chunk: neighbour count of each row, all (index, kernel value) entries, and the
    // densities of its points (rows, or ghosts: NaN where unused).
    type Chunk = (Vec<u32>, Vec<(u32, Real)>, Vec<Real>);
    let gather = |i: usize, entries: &mut Vec<(u32, Real)>| {
        let at = entries.len();
        // (j, d²) of the neighbours, then turned into (j, K) in place, dropping the point
        // itself and zero weights (same entries, same order as a visiting closure).
        grid.collect_within(pts[i], delta, entries);
        let mut m = at;
        for q in at..entries.len() {
            let (j, d2) = entries[q];
            if j as usize != i {
                let k = tri(d2.sqrt(), delta);
                if k > 0.0 {
                    entries[m] = (j, k);
                    m += 1;
                }
            }
        }
        entries.truncate(m);
        // Rows stay in the grid's visiting order (cell by cell, a fixed function of the
        // positions, so results do not depend on threads); only the representative subset
        // needs the index order it is defined on.
        if cap.is_some() {
            entries[at..].sort_unstable_by_key(|e| e.0);
        }
        entries.len() - at
    };
    // Densities of Eq. 2.2 (self included), summed over the index-sorted neighbourhood.
    let density = |entries: &[(u32, Real)]| 1.0 + entries.iter().map(|e| e.1).sum::<Real>();
    // Two parallel loops in all (rows and densities; then Eq. 2.3 written in place): on two
    // threads every extra loop costs a worker wake-up, more than the small steps it runs.
    let chunks: Vec<Chunk> = (0..n_chunks)
        .into_par_iter()
        .map(|c| {
            if c >= row_chunks {
                let lo = rows + (c - row_chunks) * CHUNK;
                let hi = (lo + CHUNK).min(n);
                let mut buf = Vec::new();
                let rho = (lo..hi)
                    .map(|g| {
                        if !grid.any_within(pts[g], delta, |j, _| j < rows) {
                            return Real::NAN;
                        }
                        buf.clear();
                        gather(g, &mut buf);
                        density(&buf)
                    })
                    .collect();
                return (Vec::new(), Vec::new(), rho);
            }
            let (lo, hi) = (c * CHUNK, ((c + 1) * CHUNK).min(rows));
            let mut counts = Vec::with_capacity(hi - lo);
            let mut entries: Vec<(u32, Real)> = Vec::with_capacity((hi - lo) * 16);
            let mut rho = Vec::with_capacity(hi - lo);
            for i in lo..hi {
                let at = entries.len();
                let m = gather(i, &mut entries);
                counts.push(m as u32);
                rho.push(density(&entries[at..at + m]));
            }
            (counts, entries, rho)
        })
        .collect();
    let mut rho = Vec::with_capacity(n);
    for c in &chunks {
        rho.extend_from_slice(&c.2);
    }
    let chunks = &chunks[..row_chunks];
    // The representative subset of row length n: every ⌈n/cap⌉-th entry.
    let stride = |n: usize| match cap {
        Some(k) => n.div_ceil(k.max(1)).max(1),
        None => 1,
    };
    // Output offsets of each chunk, from the kept lengths.
    let mut offsets = Vec::with_capacity(chunks.len());
    let mut total = 0;
    for c in chunks {
        offsets.push(total);
        total +=
            c.0.iter()
                .map(|&m| (m as usize).div_ceil(stride(m as usize)))
                .sum::<usize>();
    }
    let mut start = vec![0usize; rows + 1];
    let mut index = vec![0u32; total];
    let mut weight = vec![0.0; total];
    let mut parts = Vec::with_capacity(chunks.len());
    {
        let (mut st, mut ix, mut wt) = (&mut start[1..], &mut index[..], &mut weight[..]);
        for (k, c) in chunks.iter().enumerate() {
            let len = offsets.get(k + 1).copied().unwrap_or(total) - offsets[k];
            let (a, rest) = std::mem::take(&mut st).split_at_mut(c.0.len());
            st = rest;
            let (b, rest) = std::mem::take(&mut ix).split_at_mut(len);
            ix = rest;
            let (d, rest) = std::mem::take(&mut wt).split_at_mut(len);
            wt = rest;
            parts.push((a, b, d));
        }
    }
    // Eq. 2.3 for the requested rows, written straight into the compressed rows.
    parts
        .into_par_iter()
        .zip(chunks.par_iter())
        .zip(offsets.par_iter())
        .for_each(|(((st, ix, wt), (counts, entries, _)), &off)| {
            let (mut at, mut out) = (0, 0);
            for (s, &cnt) in st.iter_mut().zip(counts) {
                let m = cnt as usize;
                let row = &entries[at..at + m];
                let kept = m.div_ceil(stride(m));
                let (ri, rw) = (&mut ix[out..out + kept], &mut wt[out..out + kept]);
                let mut sum = 0.0;
                for ((i, w), e) in ri
                    .iter_mut()
                    .zip(rw.iter_mut())
                    .zip(row.iter().step_by(stride(m)))
                {
                    *i = e.0;
                    *w = e.1 / rho[e.0 as usize];
                    sum += *w;
                }
                if sum > 0.0 {
                    for w in rw.iter_mut() {
                        *w /= sum;
                    }
                }
                at += m;
                out += kept;
                *s = off + out;
            }
        });
    Neighbours {
        start,
        index,
        weight,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_sum_to_one_and_density_normalisation_removes_clustering_bias() {
        // Points on a line at x = 0 (query), one lone point at +0.5 and a tight cluster of
        // four at −0.5: unnormalised weights would favour the cluster 4:1; Eq. 2.2 divides
        // each cluster point by its density (≈ 4), restoring the balance.
        let mut pts = vec![V3::ZERO, V3::new(0.5, 0.0, 0.0)];
        for k in 0..4 {
            pts.push(V3::new(-0.5 - 1e-6 * k as Real, 0.0, 0.0));
        }
        let g = Grid::build(&pts, 1.0);
        let n = surface_weights(&g, 1.0);
        let row: Vec<(usize, Real)> = n.row(0).collect();
        assert_eq!(row.len(), 5);
        let total: Real = row.iter().map(|e| e.1).sum();
        assert!((total - 1.0).abs() < 1e-14);
        let lone = row.iter().find(|e| e.0 == 1).unwrap().1;
        let cluster: Real = row.iter().filter(|e| e.0 >= 2).map(|e| e.1).sum();
        // ρ_lone = 1 + K(0.5) = 1.5 (with the query) ; ρ_cluster ≈ 4 + 0.5 = 4.5: ratio ≈ 1.5/4.5·4 = 4/3.
        assert!(
            (cluster / lone - 4.0 / 3.0).abs() < 1e-4,
            "{}",
            cluster / lone
        );
    }

    #[test]
    fn one_pass_rows_equal_the_two_pass_definition() {
        let pts: Vec<V3> = (0..400)
            .map(|i| {
                let t = i as Real;
                V3::new((t * 0.37).sin(), (t * 0.73).cos(), (t * 0.11).sin() * 0.2)
            })
            .collect();
        let g = Grid::build(&pts, 0.3);
        let a = surface_weights_first(&g, 0.3, 150);
        let rho = densities(&g, 0.3);
        let b = weights(&pts[..150], &g, &rho, 0.3, true);
        // The same rows; the one-pass rows are in the grid's visiting order.
        assert_eq!(a.start, b.start);
        for i in 0..150 {
            let mut ra: Vec<(usize, Real)> = a.row(i).collect();
            ra.sort_by_key(|e| e.0);
            let rb: Vec<(usize, Real)> = b.row(i).collect();
            assert_eq!(ra.len(), rb.len());
            for (x, y) in ra.iter().zip(&rb) {
                assert_eq!(x.0, y.0);
                assert!((x.1 - y.1).abs() < 1e-14);
            }
        }
    }

    #[test]
    fn capped_rows_equal_the_subset_of_full_rows() {
        let pts: Vec<V3> = (0..600)
            .map(|i| {
                let t = i as Real;
                V3::new((t * 0.37).sin(), (t * 0.73).cos(), (t * 0.11).sin() * 0.2)
            })
            .collect();
        let g = Grid::build(&pts, 0.3);
        let full = surface_weights_first(&g, 0.3, 450);
        for k in [1, 3, 8, 1000] {
            let a = surface_weights_capped(&g, 0.3, 450, Some(k));
            let b = crate::upres::surface::subset(&full, k);
            assert_eq!(a.start, b.start, "cap {k}");
            assert_eq!(a.index, b.index, "cap {k}");
            for (x, y) in a.weight.iter().zip(&b.weight) {
                assert!((x - y).abs() < 1e-14);
            }
        }
    }

    #[test]
    fn isolated_point_has_an_empty_row() {
        let pts = [V3::ZERO, V3::new(5.0, 0.0, 0.0)];
        let g = Grid::build(&pts, 1.0);
        let n = surface_weights(&g, 1.0);
        assert_eq!(n.count(0), 0);
        assert_eq!(n.count(1), 0);
    }
}
