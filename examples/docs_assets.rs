//! Regenerates the small RGB-D fixture of the README's worked example and the pictures
//! of docs/decompose.md from the embedded scene:
//! `cargo run --release --example docs_assets`.

use iterfx::decompose::geometry::{uniform_slices, Geometry};
use iterfx::decompose::scene;
use iterfx::decompose::solve::{reconstruct, Decomposer, SolveParams, SolverKind};
use iterfx::decompose::synth::focal_stack;
use iterfx::io::image::{linear_to_srgb, map_image, write_png16, write_png8};
use iterfx::raster::{Image, Plane};
use std::path::Path;

fn srgb(planes: &[Plane]) -> Image {
    let mut img = Image::from_planes(planes.to_vec());
    map_image(&mut img, |v| linear_to_srgb(v.clamp(0.0, 1.0)));
    img
}

fn main() -> anyhow::Result<()> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // Fixture: 128×128 sRGB colour + 16-bit depth in millimetres.
    let (c, d) = scene::layered(128, 128);
    let fx = root.join("tests/fixtures/decompose/rgbd");
    write_png8(&fx.join("color.png"), &srgb(&c))?;
    let mm = Plane {
        data: d
            .data
            .iter()
            .map(|z| (1000.0 / z).round() / 65535.0)
            .collect(),
        ..d.clone()
    };
    write_png16(&fx.join("depth.png"), &Image::gray(mm))?;

    // Pictures of the default (embedded) scene, 256×256.
    let (c, d) = scene::layered(256, 256);
    let img = root.join("docs/images");
    write_png8(&img.join("scene_color.png"), &srgb(&c))?;
    let dz = Plane {
        data: d.data.iter().map(|z| (z - 0.3) / 1.7).collect(),
        ..d.clone()
    };
    write_png8(&img.join("scene_depth.png"), &Image::gray(dz))?;
    let g = Geometry {
        displays: vec![0.6, 1.2, 1.8],
        focal: uniform_slices(0.6, 1.8, 12),
        pupil_m: 0.004,
        fov_x_deg: 20.0,
        width: 256,
        height: 256,
    };
    let stack = focal_stack(&c, &d, g.pupil_m, g.pitch(), &g.focal, 32);
    for (solver, iters, tag) in [
        (SolverKind::Jacobi, 8, "jacobi8"),
        (SolverKind::Linear, 1, "linear"),
        (SolverKind::Admm, 300, "converged"),
    ] {
        let dec = Decomposer::new(
            g.clone(),
            SolveParams {
                solver,
                iterations: iters,
                ..SolveParams::default()
            },
        )?;
        let mut x: Vec<Vec<Plane>> = Vec::new();
        for ch in 0..3 {
            let s: Vec<Plane> = stack.iter().map(|f| f[ch].clone()).collect();
            x.push(dec.solve_channel(&s, Some((&c[ch], &d)), None)?.0);
        }
        for i in 0..3 {
            let planes: Vec<Plane> = x.iter().map(|ch| ch[i].clone()).collect();
            write_png8(
                &img.join(format!("decompose_{tag}_display_{i}.png")),
                &srgb(&planes),
            )?;
        }
        // The reconstruction focused on the near discs (1.8 D) and on the wall side (0.6 D).
        for f in [0.6, 1.8] {
            let rec: Vec<Plane> = x.iter().map(|ch| reconstruct(&g, ch, f)).collect();
            write_png8(
                &img.join(format!("decompose_{tag}_recon_{f:.1}D.png")),
                &srgb(&rec),
            )?;
        }
    }
    let truth = focal_stack(&c, &d, g.pupil_m, g.pitch(), &[0.6, 1.8], 32);
    write_png8(&img.join("decompose_truth_0.6D.png"), &srgb(&truth[0]))?;
    write_png8(&img.join("decompose_truth_1.8D.png"), &srgb(&truth[1]))?;
    println!("wrote {} and {}", fx.display(), img.display());
    Ok(())
}
