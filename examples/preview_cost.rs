//! The cost of upres's two previews for one frame, on one thread: the displaced surface
//! (lit by its screen-space normals, coloured by the wave) and the coarse particles, each
//! rendered at 512² and encoded as PNG, as `iterfx upres --preview` does in its output thread.
//!
//! ```text
//! iterfx upres --lambda-c 0.03125 -o /tmp/up      # the embedded double_drop, frames 4-11
//! RAYON_NUM_THREADS=1 cargo run --release --example preview_cost -- /tmp/up 8 0.03125 \
//!     tests/fixtures/upres/double_drop/frame_0008.ply
//! ```
//! Prints the median and range over 9 repeats of render and encode, per preview and in all;
//! compare with the frame's `compute_s` in `/tmp/up/report.json`. The wave colour uses the
//! height (y) here, since the displaced file carries positions only: same cost.

use iterfx::geom::V3;
use iterfx::io::image::write_png8;
use iterfx::io::particles::read_particles;
use iterfx::upres::params::Params;
use iterfx::upres::preview::{render, render_spheres, View};
use std::path::{Path, PathBuf};
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    // The allocator policy of `iterfx` itself (freed scratch planes stay mapped).
    iterfx::cli::keep_freed_memory();
    let a: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(
        a.len() == 4,
        "usage: preview_cost OUTDIR FRAME LAMBDA_C COARSE_FRAME.ply"
    );
    let frame: i64 = a[1].parse()?;
    let lambda_c: f64 = a[2].parse()?;
    let displaced = read_particles(&Path::new(&a[0]).join(format!("displaced_{frame:04}.ply")))?;
    let coarse = read_particles(Path::new(&a[3]))?;
    let lambda_f = Params::default().lengths(lambda_c).lambda_f;
    let (mut lo, mut hi) = (
        V3::new(f64::MAX, f64::MAX, f64::MAX),
        V3::new(f64::MIN, f64::MIN, f64::MIN),
    );
    for &q in &coarse.positions {
        lo = lo.min(V3(q));
        hi = hi.max(V3(q));
    }
    let view = View { lo, hi, size: 512 };
    let disp: Vec<V3> = displaced.positions.iter().map(|&q| V3(q)).collect();
    let height: Vec<f64> = disp
        .iter()
        .map(|p| p.0[1] - 0.5 * (lo.0[1] + hi.0[1]))
        .collect();
    let pts: Vec<V3> = coarse.positions.iter().map(|&q| V3(q)).collect();
    let out = std::env::temp_dir().join(format!("iterfx-preview-cost-{}", std::process::id()));
    std::fs::create_dir_all(&out)?;
    let png = |name: &str| -> PathBuf { out.join(name) };
    let (mut surf, mut coarse_t, mut total) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..9 {
        let t0 = Instant::now();
        write_png8(
            &png("preview.png"),
            &render(&disp, &height, lambda_f, 0.6 * lambda_f, &view),
        )?;
        let t1 = t0.elapsed().as_secs_f64();
        write_png8(
            &png("preview_coarse.png"),
            &render_spheres(&pts, 0.35 * lambda_c, &view),
        )?;
        let t2 = t0.elapsed().as_secs_f64();
        surf.push(t1);
        coarse_t.push(t2 - t1);
        total.push(t2);
    }
    std::fs::remove_dir_all(&out)?;
    println!(
        "{} surface points, {} coarse particles, 512², 1 thread",
        disp.len(),
        pts.len()
    );
    for (name, v) in [
        ("surface", &mut surf),
        ("coarse", &mut coarse_t),
        ("both", &mut total),
    ] {
        v.sort_by(f64::total_cmp);
        println!("{name}: median {:.4} s [{:.4}–{:.4}]", v[4], v[0], v[8]);
    }
    Ok(())
}
