//! The mathematics of chapter 4 checked against independent computations.

use crate::util::RandomPlane;
use iterfx::decompose::geometry::{uniform_slices, Geometry};
use iterfx::decompose::jacobi;
use iterfx::decompose::kernels::disk_kernel;
use iterfx::decompose::solve::{
    reconstruct, ConvChoice, Decomposer, SolveError, SolveParams, SolverKind,
};
use iterfx::decompose::solve_log::StopReason;
use iterfx::decompose::system::{Backend, Domain, NormalSystem, Row, Workspace};
use iterfx::math::Real;
use iterfx::math::SplitMix64;
use iterfx::raster::Plane;

fn geom(w: usize, h: usize, displays: &[Real], f: usize) -> Geometry {
    Geometry {
        displays: displays.to_vec(),
        focal: uniform_slices(displays[0], *displays.last().unwrap(), f),
        pupil_m: 0.004,
        fov_x_deg: 20.0,
        width: w,
        height: h,
    }
}

/// A random display image that is zero within `band` of the border, so its blurred
/// focal stack fits inside the image (exactly representable with black padding).
fn inner_random(rng: &mut SplitMix64, w: usize, h: usize, band: usize) -> Plane {
    let mut p = rng.plane(w, h);
    for y in 0..h {
        for x in 0..w {
            if x < band || y < band || x + band >= w || y + band >= h {
                *p.at_mut(x, y) = 0.0;
            }
        }
    }
    p
}

fn params(solver: SolverKind, iterations: usize) -> SolveParams {
    SolveParams {
        solver,
        iterations,
        ..SolveParams::default()
    }
}

#[test]
fn lambda_and_bound_match_appendix() {
    // ρ(Λ⁻¹C̄) = Σ_d F/λ_d (Eq. 4.19), and λ_d is the centre of C̄_dd = Σ_f ‖K̄_fd‖².
    let g = geom(64, 48, &[0.6, 1.2, 1.8], 12);
    let dec = Decomposer::new(g.clone(), params(SolverKind::Jacobi, 1)).unwrap();
    let f = g.focal.len() as Real;
    for (d, &lam) in g.displays.iter().zip(&dec.setup.lambda) {
        let direct: Real = g
            .focal
            .iter()
            .map(|&ff| disk_kernel(g.radius_px(*d, ff)).energy())
            .sum();
        assert!((lam - direct).abs() < 1e-12);
    }
    let sum: Real = dec.setup.lambda.iter().map(|l| f / l).sum();
    assert!((dec.setup.alpha_hat - 1.0 / sum).abs() < 1e-12 / sum);
    assert!((dec.setup.alpha_strict_bound - 2.0 / sum).abs() < 1e-12 / sum);
    assert!((dec.setup.alpha - 0.75 / sum).abs() < 1e-12 / sum);
}

#[test]
fn dc_eigenvector_attains_the_bound() {
    // Eq. 4.18: constant images x_d = 1/λ_d (the vector Λ⁻¹1) form an eigenvector of
    // Λ⁻¹C̄ with eigenvalue γ = Σ_d F/λ_d. Check it at the centre, far from the borders,
    // with blur large enough that the λ_d differ.
    let g = Geometry {
        fov_x_deg: 4.0,
        ..geom(64, 64, &[0.6, 1.2, 1.8], 5)
    };
    let zeros: Vec<Plane> = g
        .focal
        .iter()
        .map(|_| Plane::zeros(64 + 2 * g.pad(), 64 + 2 * g.pad()))
        .collect();
    let rows: Vec<Row> = g
        .focal
        .iter()
        .zip(&zeros)
        .map(|(&f, t)| Row {
            weight: 1.0,
            kernels: g.kernels_at(f),
            target: t,
        })
        .collect();
    let sys = NormalSystem::new(
        &rows,
        64,
        64,
        Domain::Padded { pad: g.pad() },
        Backend::Direct,
    );
    assert!(
        2 * g.pad() + 1 < 32,
        "the centre must be unaffected by the borders"
    );
    assert!((sys.lambda[0] - sys.lambda[1]).abs() > 0.05 * sys.lambda[1]);
    let gamma: Real = sys.lambda.iter().map(|l| 5.0 / l).sum();
    let x: Vec<Plane> = sys
        .lambda
        .iter()
        .map(|l| Plane::from_fn(64, 64, |_, _| 1.0 / l))
        .collect();
    let cx = sys.apply(&x);
    for (d, c) in cx.iter().enumerate() {
        let lhs = c.at(32, 32) / sys.lambda[d];
        let rhs = gamma / sys.lambda[d];
        assert!(
            (lhs - rhs).abs() < 1e-9 * rhs,
            "display {d}: {lhs} vs {rhs}"
        );
    }
    let rho = sys.rho_bound();
    let sum: Real = sys.lambda.iter().map(|l| 5.0 / l).sum();
    assert!((rho - sum).abs() < 1e-9 * sum);
}

#[test]
fn fft_and_direct_backends_agree() {
    let mut rng = SplitMix64::new(3);
    let g = geom(37, 29, &[0.5, 1.3, 2.1], 6);
    let stack: Vec<Plane> = g.focal.iter().map(|_| rng.plane(37, 29)).collect();
    let mut outs = Vec::new();
    for conv in [ConvChoice::Direct, ConvChoice::Fft] {
        let p = SolveParams {
            conv,
            iterations: 6,
            ..SolveParams::default()
        };
        let dec = Decomposer::new(g.clone(), p).unwrap();
        let (x, log) = dec.solve_channel(&stack, None, None).unwrap();
        outs.push((x, log));
    }
    for (a, b) in outs[0].0.iter().zip(&outs[1].0) {
        for (u, v) in a.data.iter().zip(&b.data) {
            assert!((u - v).abs() < 1e-10, "{u} vs {v}");
        }
    }
    for (a, b) in outs[0].1.objective.iter().zip(&outs[1].1.objective) {
        assert!((a - b).abs() < 1e-9 * a.abs().max(1.0));
    }
}

#[test]
fn objective_matches_explicit_residual() {
    // ½‖Kx − b‖² from the normal-equation form equals the explicit sum over slices.
    let mut rng = SplitMix64::new(5);
    let g = geom(24, 20, &[0.6, 1.2], 4);
    let pad = g.pad();
    let stack: Vec<Plane> = g.focal.iter().map(|_| rng.plane(24, 20)).collect();
    let padded: Vec<Plane> = stack.iter().map(|p| p.padded(pad, 0.0)).collect();
    let rows: Vec<Row> = g
        .focal
        .iter()
        .zip(&padded)
        .map(|(&f, t)| Row {
            weight: 1.0,
            kernels: g.kernels_at(f),
            target: t,
        })
        .collect();
    for backend in [Backend::Direct, Backend::Fft] {
        let sys = NormalSystem::new(&rows, 24, 20, Domain::Padded { pad }, backend);
        let x: Vec<Plane> = (0..2).map(|_| rng.plane(24, 20)).collect();
        let obj = jacobi::objective_of(&sys, &x, &mut Workspace::default());
        // Explicit: reconstruct on the padded grid.
        let xp: Vec<Plane> = x.iter().map(|p| p.padded(pad, 0.0)).collect();
        let gp = Geometry {
            width: 24 + 2 * pad,
            height: 20 + 2 * pad,
            ..g.clone()
        };
        // Same pitch: fov scales with width.
        let gp = Geometry {
            fov_x_deg: 2.0 * ((g.pitch() * gp.width as Real) / 2.0).atan().to_degrees(),
            ..gp
        };
        let mut explicit = 0.0;
        for (&f, b) in g.focal.iter().zip(&padded) {
            let rec = reconstruct(&gp, &xp, f);
            explicit += 0.5
                * rec
                    .data
                    .iter()
                    .zip(&b.data)
                    .map(|(a, c)| (a - c) * (a - c))
                    .sum::<Real>();
        }
        assert!(
            (obj - explicit).abs() < 1e-9 * explicit,
            "{backend:?}: {obj} vs {explicit}"
        );
    }
}

#[test]
fn objective_non_increasing_below_bound_and_divergence_detected_above() {
    let mut rng = SplitMix64::new(9);
    let g = geom(40, 40, &[0.6, 1.2, 1.8], 8);
    let stack: Vec<Plane> = g.focal.iter().map(|_| rng.plane(40, 40)).collect();
    for rel in [0.25, 0.75, 1.0] {
        let p = SolveParams {
            alpha_rel_hat: rel,
            blur_gradient_steps: 0,
            iterations: 60,
            ..SolveParams::default()
        };
        let dec = Decomposer::new(g.clone(), p).unwrap();
        let (_, log) = dec.solve_channel(&stack, None, None).unwrap();
        assert_eq!(log.stop_reason, StopReason::IterationLimit);
        for w in log.objective.windows(2) {
            assert!(
                w[1] <= w[0] * (1.0 + 1e-12),
                "α = {rel}·α̂: {} → {}",
                w[0],
                w[1]
            );
        }
        assert!(log.objective.last().unwrap() < &(0.5 * log.objective[0]));
    }
    // Beyond the strict bound: refused without --force …
    let p = SolveParams {
        alpha_rel_hat: 2.5,
        blur_gradient_steps: 0,
        iterations: 60,
        ..SolveParams::default()
    };
    assert!(matches!(
        Decomposer::new(g.clone(), p.clone()),
        Err(SolveError::AlphaBeyondBound { .. })
    ));
    // … and with it, divergence is detected and reported.
    let dec = Decomposer::new(g.clone(), SolveParams { force: true, ..p }).unwrap();
    let (_, log) = dec.solve_channel(&stack, None, None).unwrap();
    assert_eq!(log.stop_reason, StopReason::Diverged);
    assert!(log.diverged_at.is_some());
}

#[test]
fn exactly_representable_stack_is_reconstructed() {
    let (w, h) = (40, 36);
    let g = geom(w, h, &[0.6, 1.2, 1.8], 9);
    let mut rng = SplitMix64::new(21);
    let band = 2 * g.pad() + 1;
    let xs: Vec<Plane> = (0..3).map(|_| inner_random(&mut rng, w, h, band)).collect();
    let stack: Vec<Plane> = g.focal.iter().map(|&f| reconstruct(&g, &xs, f)).collect();
    let scale: Real = stack
        .iter()
        .map(|p| p.data.iter().map(|v| v * v).sum::<Real>())
        .sum::<Real>();
    for (solver, iters, tol) in [
        (SolverKind::Admm, 300, 1e-8),
        (SolverKind::Jacobi, 3000, 1e-5),
    ] {
        let dec = Decomposer::new(g.clone(), params(solver, iters)).unwrap();
        let (x, log) = dec.solve_channel(&stack, None, None).unwrap();
        let mut err = 0.0;
        for (&f, b) in g.focal.iter().zip(&stack) {
            let rec = reconstruct(&g, &x, f);
            err += rec
                .data
                .iter()
                .zip(&b.data)
                .map(|(a, c)| (a - c) * (a - c))
                .sum::<Real>();
        }
        let rel = (err / scale).sqrt();
        assert!(
            rel < tol,
            "{solver:?}: relative reconstruction error {rel:e} after {} iterations",
            log.iterations
        );
    }
}

#[test]
fn linear_blending_passes_a_plane_on_a_display_plane_unchanged() {
    use iterfx::decompose::linear;
    let mut rng = SplitMix64::new(4);
    let g = geom(20, 14, &[0.6, 1.2, 1.8], 5);
    let color = rng.plane(20, 14);
    let depth = Plane::from_fn(20, 14, |_, _| 1.2);
    let x = linear::blend(&g.displays, &color, &depth);
    assert_eq!(x[1], color);
    assert!(x[0].data.iter().chain(&x[2].data).all(|v| *v == 0.0));
    // Seen focused on that plane, the reconstruction is the image itself.
    assert_eq!(reconstruct(&g, &x, 1.2).data, color.data);
    // Between planes the split is by dioptric distance and conserves radiance.
    let w = linear::weights(&g.displays, 0.75);
    assert!((w[0] - 0.75).abs() < 1e-15 && (w[1] - 0.25).abs() < 1e-15 && w[2] == 0.0);
    assert_eq!(linear::weights(&g.displays, 0.1), vec![1.0, 0.0, 0.0]);
    assert_eq!(linear::weights(&g.displays, 3.0), vec![0.0, 0.0, 1.0]);
}

/// Dense `K` (rows: padded pixels of every slice, columns: image pixels of every display)
/// built pixel by pixel from the kernels, independent of the convolution code.
fn dense_k(
    g: &Geometry,
    kernels: &[Vec<iterfx::decompose::kernels::Kernel>],
    pad: usize,
) -> Vec<Vec<Real>> {
    let (w, h) = (g.width, g.height);
    let (pw, ph) = (w + 2 * pad, h + 2 * pad);
    let nd = g.displays.len();
    let mut rows = vec![vec![0.0; nd * w * h]; kernels.len() * pw * ph];
    for (f, ks) in kernels.iter().enumerate() {
        for (d, k) in ks.iter().enumerate() {
            for qy in 0..h {
                for qx in 0..w {
                    for py in 0..ph {
                        for px in 0..pw {
                            let dx = px as isize - (qx + pad) as isize;
                            let dy = py as isize - (qy + pad) as isize;
                            let v = k.tap(dx, dy);
                            if v != 0.0 {
                                rows[f * pw * ph + py * pw + px][d * w * h + qy * w + qx] = v;
                            }
                        }
                    }
                }
            }
        }
    }
    rows
}

#[test]
fn blur_gradient_step_changes_the_first_iterate_as_eq_4_15_predicts() {
    let (w, h) = (7, 6);
    let g = Geometry {
        pupil_m: 0.008,
        fov_x_deg: 1.0,
        ..geom(w, h, &[0.5, 1.5], 3)
    };
    let pad = g.pad();
    assert!(pad >= 1, "kernels must blur for the test to mean something");
    let mut rng = SplitMix64::new(17);
    let stack: Vec<Plane> = g.focal.iter().map(|_| rng.plane(w, h)).collect();
    let beta = 250.0;
    let kernels: Vec<_> = g.focal.iter().map(|&f| g.kernels_at(f)).collect();
    let grads: Vec<Vec<_>> = kernels
        .windows(2)
        .map(|p| {
            p[1].iter()
                .zip(&p[0])
                .map(|(a, b)| a.combine(1.0, b, -1.0))
                .collect()
        })
        .collect();
    let k = dense_k(&g, &kernels, pad);
    let kg = dense_k(&g, &grads, pad);
    let b: Vec<Real> = stack.iter().flat_map(|p| p.padded(pad, 0.0).data).collect();
    let bg: Vec<Real> = jacobi::differences(&stack)
        .iter()
        .flat_map(|p| p.padded(pad, 0.0).data)
        .collect();
    let n = 2 * w * h;
    // r' = Kᵀb + βK'ᵀb', λ'_d = diag(KᵀK + βK'ᵀK') (constant per display).
    let mut r = vec![0.0; n];
    let mut diag = vec![0.0; n];
    for (row, bv) in k.iter().zip(&b) {
        for j in 0..n {
            r[j] += row[j] * bv;
            diag[j] += row[j] * row[j];
        }
    }
    for (row, bv) in kg.iter().zip(&bg) {
        for j in 0..n {
            r[j] += beta * row[j] * bv;
            diag[j] += beta * row[j] * row[j];
        }
    }
    let lam = [diag[0], diag[w * h]];
    let alpha = 0.75 / (3.0 / lam[0] + 3.0 / lam[1]);
    let expected: Vec<Real> = (0..n)
        .map(|j| (alpha / lam[j / (w * h)] * r[j]).clamp(0.0, 1.0))
        .collect();
    for conv in [ConvChoice::Direct, ConvChoice::Fft] {
        let p = SolveParams {
            iterations: 1,
            blur_gradient_steps: 1,
            beta,
            conv,
            ..SolveParams::default()
        };
        let dec = Decomposer::new(g.clone(), p).unwrap();
        let (x, _) = dec.solve_channel(&stack, None, None).unwrap();
        let got: Vec<Real> = x.iter().flat_map(|p| p.data.clone()).collect();
        for (a, e) in got.iter().zip(&expected) {
            assert!((a - e).abs() < 1e-12, "{conv:?}: {a} vs {e}");
        }
        // And it is not the plain first step.
        let plain = Decomposer::new(
            g.clone(),
            SolveParams {
                iterations: 1,
                blur_gradient_steps: 0,
                conv,
                ..SolveParams::default()
            },
        )
        .unwrap()
        .solve_channel(&stack, None, None)
        .unwrap()
        .0;
        let diff: Real = plain
            .iter()
            .zip(&x)
            .map(|(a, b)| {
                a.data
                    .iter()
                    .zip(&b.data)
                    .map(|(u, v)| (u - v).abs())
                    .sum::<Real>()
            })
            .sum();
        assert!(diff > 1e-3);
    }
}

#[test]
fn synthesis_of_one_plane_is_exactly_the_disk_blur() {
    use iterfx::decompose::conv::convolve;
    use iterfx::decompose::synth::focal_stack;
    let (w, h) = (33, 21);
    let g = geom(w, h, &[0.6, 1.8], 7);
    let mut rng = SplitMix64::new(8);
    let c = rng.plane(w, h);
    for z in [0.3, 1.0, 1.8] {
        let depth = Plane::from_fn(w, h, |_, _| z);
        let stack = focal_stack(
            std::slice::from_ref(&c),
            &depth,
            g.pupil_m,
            g.pitch(),
            &g.focal,
            32,
        );
        for (&f, s) in g.focal.iter().zip(&stack) {
            let expect = convolve(&c, &disk_kernel(g.radius_px(z, f)));
            for (a, b) in s[0].data.iter().zip(&expect.data) {
                assert!((a - b).abs() < 1e-12, "z={z} f={f}");
            }
        }
    }
}

#[test]
fn synthesis_respects_occlusion() {
    use iterfx::decompose::synth::focal_stack;
    // A near opaque square (value 1, 2 D) in front of a far wall (value 0.2, 0.5 D):
    // focused on the square, its inside shows exactly 1 and nothing of the wall.
    let (w, h) = (48, 48);
    let g = Geometry {
        fov_x_deg: 5.0,
        ..geom(w, h, &[0.5, 2.0], 2)
    };
    assert!(g.radius_px(2.0, 0.5) > 1.0);
    let inside = |x: usize, y: usize| (12..36).contains(&x) && (12..36).contains(&y);
    let c = Plane::from_fn(w, h, |x, y| if inside(x, y) { 1.0 } else { 0.2 });
    let depth = Plane::from_fn(w, h, |x, y| if inside(x, y) { 2.0 } else { 0.5 });
    let s = focal_stack(
        std::slice::from_ref(&c),
        &depth,
        g.pupil_m,
        g.pitch(),
        &[2.0, 0.5],
        8,
    );
    for y in 12..36 {
        for x in 12..36 {
            assert!((s[0][0].at(x, y) - 1.0).abs() < 1e-12);
        }
    }
    // Focused on the wall, the blurred square's edge covers the wall partially:
    // values between 0.2 and 1 in a band around the square, never above 1.
    assert!(s[1][0].data.iter().all(|v| *v <= 1.0 + 1e-12));
    let edge = s[1][0].at(11, 24);
    assert!(edge > 0.2 && edge < 1.0, "{edge}");
}

#[test]
fn admm_and_jacobi_reach_the_same_constrained_optimum() {
    let mut rng = SplitMix64::new(31);
    let g = geom(24, 20, &[0.6, 1.2, 1.8], 6);
    let stack: Vec<Plane> = g.focal.iter().map(|_| rng.plane(24, 20)).collect();
    let run = |solver, iterations| {
        let dec = Decomposer::new(g.clone(), params(solver, iterations)).unwrap();
        let (x, log) = dec.solve_channel(&stack, None, None).unwrap();
        (x, *log.objective.last().unwrap())
    };
    let (xa, fa) = run(SolverKind::Admm, 600);
    let (xj, fj) = run(SolverKind::Jacobi, 6000);
    assert!((fa - fj).abs() < 1e-6 * fj, "ADMM {fa} vs Jacobi {fj}");
    // Fast ADMM with restarts reaches the same optimum.
    let p = SolveParams {
        admm_accelerate: true,
        ..params(SolverKind::Admm, 600)
    };
    let (_, log) = Decomposer::new(g.clone(), p)
        .unwrap()
        .solve_channel(&stack, None, None)
        .unwrap();
    let ff = *log.objective.last().unwrap();
    assert!((ff - fj).abs() < 1e-6 * fj, "fast ADMM {ff} vs Jacobi {fj}");
    assert!(xa
        .iter()
        .flat_map(|p| &p.data)
        .all(|v| (0.0..=1.0).contains(v)));
    let diff = xa
        .iter()
        .zip(&xj)
        .flat_map(|(a, b)| a.data.iter().zip(&b.data))
        .map(|(u, v)| (u - v).abs())
        .fold(0.0, Real::max);
    assert!(diff < 1e-2, "max display difference {diff}");
}

#[test]
fn narain_baseline_descends_and_stays_feasible() {
    let mut rng = SplitMix64::new(12);
    let g = geom(30, 26, &[0.6, 1.2, 1.8], 6);
    let stack: Vec<Plane> = g.focal.iter().map(|_| rng.plane(30, 26)).collect();
    let dec = Decomposer::new(g, params(SolverKind::Narain, 40)).unwrap();
    let (x, log) = dec.solve_channel(&stack, None, None).unwrap();
    assert_eq!(log.stop_reason, StopReason::IterationLimit);
    for w in log.objective.windows(2) {
        assert!(w[1] <= w[0] * (1.0 + 1e-12));
    }
    assert!(x.iter().all(|p| p.width == 30 && p.height == 26));
    assert!(x
        .iter()
        .flat_map(|p| &p.data)
        .all(|v| (0.0..=1.0).contains(v)));
}

#[test]
fn extremes_of_slices_spacing_and_size() {
    let mut rng = SplitMix64::new(2);
    for (w, h, displays, f) in [
        (1usize, 1usize, vec![0.6, 1.2, 1.8], 12usize),
        (17, 5, vec![0.6, 1.2, 1.8], 1),
        (16, 16, vec![0.6, 1.2, 1.8], 40),
        (16, 16, vec![1.0, 1.1, 1.2], 5),
        (16, 16, vec![0.2, 2.2, 4.2], 5),
        (40, 17, vec![0.6, 1.2], 4),
    ] {
        let g = geom(w, h, &displays, f);
        let stack: Vec<Plane> = g.focal.iter().map(|_| rng.plane(w, h)).collect();
        for solver in [SolverKind::Jacobi, SolverKind::Admm, SolverKind::Narain] {
            let dec = Decomposer::new(g.clone(), params(solver, 10)).unwrap();
            let (x, log) = dec.solve_channel(&stack, None, None).unwrap();
            assert_ne!(
                log.stop_reason,
                StopReason::Diverged,
                "{w}x{h} F={f} {displays:?} {solver:?}"
            );
            assert!(x.iter().all(|p| p.width == w && p.height == h));
            assert!(x
                .iter()
                .flat_map(|p| &p.data)
                .all(|v| v.is_finite() && (0.0..=1.0).contains(v)));
            let (first, last) = (log.objective[0], *log.objective.last().unwrap());
            assert!(
                last <= first,
                "{w}x{h} F={f} {displays:?} {solver:?}: {first} → {last}"
            );
        }
    }
}

#[test]
fn channels_are_solved_independently() {
    // The operator is shared between channels; solving one channel must not depend on
    // which channels were solved before with the same decomposer.
    let mut rng = SplitMix64::new(40);
    let g = geom(20, 20, &[0.6, 1.2, 1.8], 5);
    let a: Vec<Plane> = g.focal.iter().map(|_| rng.plane(20, 20)).collect();
    let b: Vec<Plane> = g.focal.iter().map(|_| rng.plane(20, 20)).collect();
    for solver in [SolverKind::Jacobi, SolverKind::Admm, SolverKind::Narain] {
        let dec = Decomposer::new(g.clone(), params(solver, 6)).unwrap();
        let first = dec.solve_channel(&a, None, None).unwrap().0;
        let _ = dec.solve_channel(&b, None, None).unwrap();
        let again = dec.solve_channel(&a, None, None).unwrap().0;
        let fresh = Decomposer::new(g.clone(), params(solver, 6))
            .unwrap()
            .solve_channel(&a, None, None)
            .unwrap()
            .0;
        assert_eq!(first, again);
        assert_eq!(first, fresh);
    }
}

#[test]
fn warm_start_continues_from_the_previous_solution() {
    // Starting from a previous result of the same stack, the first objective is the
    // previous final one and it keeps decreasing (the --warm-start path for sequences).
    let mut rng = SplitMix64::new(77);
    let g = geom(24, 24, &[0.6, 1.2, 1.8], 6);
    let stack: Vec<Plane> = g.focal.iter().map(|_| rng.plane(24, 24)).collect();
    let p = SolveParams {
        blur_gradient_steps: 0,
        iterations: 10,
        ..SolveParams::default()
    };
    let dec = Decomposer::new(g, p).unwrap();
    let (x1, log1) = dec.solve_channel(&stack, None, None).unwrap();
    let (_, log2) = dec.solve_channel(&stack, None, Some(&x1)).unwrap();
    let last = *log1.objective.last().unwrap();
    assert!((log2.objective[0] - last).abs() < 1e-9 * last);
    assert!(log2.objective.last().unwrap() < &last);
}
