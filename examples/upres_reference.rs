//! Compares upres surfaces with a reference implementation's by the accuracy metric of
//! `upres::compare`: per frame, the reference's points covered within 0.5λc, our points near
//! the reference, and the mean point-to-plane distance both ways (planes fitted within λc),
//! in λc.
//!
//! ```text
//! cargo run --release --example upres_reference -- OURS REFERENCE LAMBDA_C [FIRST-LAST:STEP]
//! ```
//! `OURS` holds `surface_NNNN.ply` (iterfx upres), `REFERENCE` holds `surf_NNNN.ply` (e.g.
//! `../shared/data/wall_splash_surfturb`, mantaflow's surface-turbulence plugin). Prints a
//! Markdown table and, at the end, whether every frame is at equal quality (coverage ≥ 98 %,
//! both mean distances ≤ 0.08λc).

use iterfx::geom::V3;
use iterfx::io::particles::read_particles;
use iterfx::pipeline::FrameRange;
use iterfx::upres::compare::compare;
use std::path::PathBuf;

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    if a.len() < 3 {
        anyhow::bail!("usage: upres_reference OURS REFERENCE LAMBDA_C [FIRST-LAST:STEP]");
    }
    let (ours, reference) = (PathBuf::from(&a[0]), PathBuf::from(&a[1]));
    let lambda_c: f64 = a[2].parse()?;
    let range =
        FrameRange::parse(a.get(3).map_or("0-75:5", |s| s.as_str())).map_err(anyhow::Error::msg)?;
    let load = |p: PathBuf| -> anyhow::Result<Vec<V3>> {
        Ok(read_particles(&p)?
            .positions
            .iter()
            .map(|&x| V3(x))
            .collect())
    };
    println!("| frame | points | reference | coverage | precision | to reference (λc) | from reference (λc) |");
    println!("|---:|---:|---:|---:|---:|---:|---:|");
    let mut equal = true;
    for f in range.frames() {
        let r = reference.join(format!("surf_{f:04}.ply"));
        if !r.is_file() {
            continue;
        }
        let o = load(ours.join(format!("surface_{f:04}.ply")))?;
        let c = compare(&o, &load(r)?, 0.5 * lambda_c, lambda_c, lambda_c);
        equal &= c.coverage >= 0.98 && c.to_reference <= 0.08 && c.from_reference <= 0.08;
        println!(
            "| {f} | {} | {} | {:.1} % | {:.1} % | {:.3} | {:.3} |",
            c.points,
            c.reference_points,
            100.0 * c.coverage,
            100.0 * c.precision,
            c.to_reference,
            c.from_reference
        );
    }
    println!(
        "\nequal quality on every frame (coverage ≥ 98 %, distances ≤ 0.08λc): {}",
        if equal { "yes" } else { "no" }
    );
    Ok(())
}
