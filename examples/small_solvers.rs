//! Per-call cost of the small dense solves of the upres hot loops, the hand-written code
//! against nalgebra: the 3×3 solve of the normals' plane fit (Algorithm 2.1, Cramer's rule in
//! `upres::normals::solve3`; also the shape of `smoke::warp`'s Newton step) against
//! nalgebra's LU and closed-form inverse, and the N×N Cholesky solves of the Laplacian fits
//! (N = 3, 5, 6; `upres::laplacian::solve`, public for this comparison) against
//! nalgebra's `Cholesky`. These measurements are why those solvers stay hand-written
//! (docs/BENCHMARKS.md). Systems are weighted normal equations of random neighbourhoods, as in
//! the solvers. Prints the median of 5 interleaved rounds:
//! `cargo run --release --example small_solvers [calls per round]`.

// The baselines are the crate's code as it stands (index loops; `!(a > b)` rejects NaN).
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use iterfx::math::{Real, SplitMix64};
use iterfx::upres::normals::solve3;
use nalgebra::{Cholesky, Matrix3, SMatrix, SVector, Vector3};
use std::hint::black_box;
use std::time::Instant;

/// `solve3`'s singularity test, then nalgebra's LU with partial pivoting.
fn lu3(m: [[Real; 3]; 3], b: [Real; 3]) -> Option<[Real; 3]> {
    let m = Matrix3::from_fn(|r, c| m[r][c]);
    let scale = m.amax();
    let d = m.determinant();
    if !d.is_finite() || d.abs() <= 1e-12 * scale.powi(3) || scale == 0.0 {
        return None;
    }
    m.lu().solve(&Vector3::from(b)).map(Into::into)
}

/// `solve3`'s singularity test, then nalgebra's closed-form 3×3 inverse.
fn inv3(m: [[Real; 3]; 3], b: [Real; 3]) -> Option<[Real; 3]> {
    let m = Matrix3::from_fn(|r, c| m[r][c]);
    let scale = m.amax();
    let d = m.determinant();
    if !d.is_finite() || d.abs() <= 1e-12 * scale.powi(3) || scale == 0.0 {
        return None;
    }
    m.try_inverse().map(|i| (i * Vector3::from(b)).into())
}

/// The nalgebra version, as in `laplacian::solve`.
fn cholesky_nalgebra<const N: usize>(a: &mut [[Real; N]; N], b: &mut [Real; N], rel: Real) -> bool {
    let dmax = (0..N).fold(0.0, |m: Real, k| m.max(a[k][k]));
    if !(dmax > 0.0 && dmax.is_finite()) {
        return false;
    }
    let tol = (rel * dmax).sqrt();
    let Some(chol) = Cholesky::new(SMatrix::<Real, N, N>::from_fn(|r, c| a[r][c])) else {
        return false;
    };
    if (0..N).any(|k| !(chol.l_dirty()[(k, k)] > tol)) {
        return false;
    }
    let mut x = SVector::<Real, N>::from(*b);
    chol.solve_mut(&mut x);
    b.copy_from_slice(x.as_slice());
    true
}

/// `count` normal-equation systems Σ w p pᵀ, Σ w y p of 12 random neighbours each.
fn systems<const N: usize>(count: usize, seed: u64) -> Vec<([[Real; N]; N], [Real; N])> {
    let mut rng = SplitMix64::new(seed);
    (0..count)
        .map(|_| {
            let mut a = [[0.0; N]; N];
            let mut b = [0.0; N];
            for _ in 0..12 {
                let (u, v) = (rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
                let full = [1.0, u, v, u * u, u * v, v * v];
                // N = 3: 1, u, v; N = 5: u … v²; N = 6: 1 … v².
                let p: [Real; N] = std::array::from_fn(|k| full[k + usize::from(N == 5)]);
                let (w, y) = (rng.uniform(), rng.range(-1.0, 1.0));
                for r in 0..N {
                    b[r] += w * p[r] * y;
                    for c in 0..N {
                        a[r][c] += w * p[r] * p[c];
                    }
                }
            }
            (a, b)
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// ns per call of `hand` and `nal` over `sys`, median of 5 interleaved rounds.
fn time<S: Clone>(
    sys: &[S],
    hand: impl Fn(&mut S) -> bool,
    nal: impl Fn(&mut S) -> bool,
) -> (f64, f64) {
    let (mut th, mut tn) = (Vec::new(), Vec::new());
    for _ in 0..5 {
        for (f, out) in [(&hand as &dyn Fn(&mut S) -> bool, &mut th), (&nal, &mut tn)] {
            let mut work = sys.to_vec();
            let t = Instant::now();
            let mut ok = 0usize;
            for s in work.iter_mut() {
                ok += f(black_box(s)) as usize;
            }
            black_box(ok);
            out.push(t.elapsed().as_secs_f64() * 1e9 / sys.len() as f64);
        }
    }
    (median(th), median(tn))
}

fn report(name: &str, (hand, nal): (f64, f64)) {
    println!(
        "{name:<28} hand {hand:6.1} ns   nalgebra {nal:6.1} ns   ratio {:.2}",
        nal / hand
    );
}

fn main() {
    let calls: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1_000_000);
    let s3 = systems::<3>(calls, 1);
    report(
        "3x3 solve: LU",
        time(
            &s3,
            |(m, b)| solve3(*m, *b).is_some_and(|x| x[0] > 0.0),
            |(m, b)| lu3(*m, *b).is_some_and(|x| x[0] > 0.0),
        ),
    );
    report(
        "3x3 solve: inverse",
        time(
            &s3,
            |(m, b)| solve3(*m, *b).is_some_and(|x| x[0] > 0.0),
            |(m, b)| inv3(*m, *b).is_some_and(|x| x[0] > 0.0),
        ),
    );
    report(
        "Cholesky 3 (affine fit)",
        time(
            &s3,
            |(a, b)| iterfx::upres::laplacian::solve(a, b, 1e-12),
            |(a, b)| cholesky_nalgebra(a, b, 1e-12),
        ),
    );
    let s5 = systems::<5>(calls, 2);
    report(
        "Cholesky 5 (LB fit)",
        time(
            &s5,
            |(a, b)| iterfx::upres::laplacian::solve(a, b, 1e-9),
            |(a, b)| cholesky_nalgebra(a, b, 1e-9),
        ),
    );
    let s6 = systems::<6>(calls, 3);
    report(
        "Cholesky 6 (quadric fit)",
        time(
            &s6,
            |(a, b)| iterfx::upres::laplacian::solve(a, b, 1e-9),
            |(a, b)| cholesky_nalgebra(a, b, 1e-9),
        ),
    );
    // Agreement on the same systems (relative difference of the solutions).
    let worst = s6
        .iter()
        .filter_map(|(a, b)| {
            let (mut a1, mut b1, mut a2, mut b2) = (*a, *b, *a, *b);
            (iterfx::upres::laplacian::solve(&mut a1, &mut b1, 1e-9)
                && cholesky_nalgebra(&mut a2, &mut b2, 1e-9))
            .then(|| {
                let n = b1.iter().map(|v| v.abs()).fold(0.0, Real::max);
                b1.iter()
                    .zip(&b2)
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0, Real::max)
                    / n
            })
        })
        .fold(0.0, Real::max);
    println!("Cholesky 6: largest relative difference of the solutions {worst:.1e}");
}
