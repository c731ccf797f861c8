//! Compares the 4-neighbour transport of §3.5.2 (Eq. 3.23, corrected weights; and the
//! corrected Eq. 3.22 trig weights) with the accurate transport (projection onto every
//! overlapping same-layer basis): relative L² error and energy of one moved unit basis,
//! and time per moved basis on a lattice.
//! `cargo run --release --example smoke_transport`.

use iterfx::math::SplitMix64;
use iterfx::smoke::basis::analytic::{Basis2, Tiling};
use iterfx::smoke::model::lattice_2d::{Lattice, LatticeSpec};
use iterfx::smoke::model::transport::{shift_quality, Method, Transporter};
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let shifts = [[0.1, 0.0], [0.25, 0.25], [0.5, 0.0], [0.5, 0.5]];
    for (k, tiling) in [
        ([1, 1], Tiling::Quarter),
        ([1, 2], Tiling::Quarter),
        ([1, 1], Tiling::Half),
    ] {
        let b = Basis2::derive(k)?;
        println!(
            "\nk = {k:?}, φ = {}: moved unit basis, shift in lattice spacings",
            tiling.phi()
        );
        println!("| shift (α/φ, β/φ) | linear L² err | linear energy | trig L² err | trig energy | trig Σw | accurate L² err | accurate energy | accurate bases |");
        println!("|---|---|---|---|---|---|---|---|---|");
        for s in shifts {
            let l = shift_quality(&b, tiling, s, Method::Linear);
            let t = shift_quality(&b, tiling, s, Method::Trig);
            let a = shift_quality(&b, tiling, s, Method::Accurate);
            println!(
                "| ({}, {}) | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {} |",
                s[0],
                s[1],
                l.rel_l2,
                l.energy,
                t.rel_l2,
                t.energy,
                t.coeff_sum,
                a.rel_l2,
                a.energy,
                a.nodes
            );
        }
    }
    // Time per moved basis on a one-layer φ = 1/4 lattice (every basis moves).
    let lat = Lattice::new(LatticeSpec {
        lo: [0.0, 0.0],
        hi: [8.0, 8.0],
        levels: 1,
        ..LatticeSpec::default()
    })?;
    let n = lat.len();
    let sp = lat.layers()[0].spacing;
    let mut rng = SplitMix64::new(12345);
    let mut rnd = || rng.uniform() - 0.5;
    let disp: Vec<[f64; 2]> = (0..n)
        .map(|_| [rnd() * 2.0 * sp[0], rnd() * 2.0 * sp[1]])
        .collect();
    let coeffs: Vec<f64> = (0..n).map(|_| rnd()).collect();
    println!(
        "\nTime per moved basis, {n} bases, one k = (1,1) layer, φ = 1/4, {} threads:",
        rayon::current_num_threads()
    );
    println!("| method | µs per basis | Σc after / before |");
    println!("|---|---|---|");
    let before: f64 = coeffs.iter().sum();
    for m in [Method::Linear, Method::Trig, Method::Accurate] {
        let tr = Transporter::new(&lat, m);
        let reps = if m == Method::Accurate { 3 } else { 200 };
        let t0 = Instant::now();
        let mut out = Vec::new();
        for _ in 0..reps {
            out = tr.move_coefficients(&lat, &coeffs, &disp)?.0;
        }
        let us = t0.elapsed().as_secs_f64() * 1e6 / (reps * n) as f64;
        let after: f64 = out.iter().sum();
        println!("| {m:?} | {us:.3} | {:.3} |", after / before);
    }
    Ok(())
}
