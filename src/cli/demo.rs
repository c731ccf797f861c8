//! `iterfx demo`: every subcommand on its embedded scene.

use crate::decompose::params::Params;
use anyhow::Result;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Where to write the demo outputs.
    #[arg(short, long, default_value = "iterfx-out", value_name = "DIR")]
    pub output: PathBuf,
}

pub fn run(a: &Args) -> Result<()> {
    let dir = a.output.join("decompose");
    let mut r = super::decompose::Resolved::embedded(Params::default());
    r.io.output = Some(dir.display().to_string());
    r.io.write_reconstruction = true;
    r.run.report = Some(dir.join("report.json").display().to_string());
    let p = &r.params;
    let t = std::time::Instant::now();
    let report = super::decompose::run_resolved(&r)?;
    let rmse = report.frames[0]["ground_truth"]["rmse_mean"]
        .as_f64()
        .unwrap_or(f64::NAN);
    println!(
        "decompose: embedded layered scene, 3 displays (0.6/1.2/1.8 D), 12 focal slices, {} Jacobi iterations: \
         mean RMSE {rmse:.4} against a 23-slice ground truth; {:.1} s",
        p.iterations,
        t.elapsed().as_secs_f64()
    );
    println!("  displays and reconstructions: {}", dir.display());
    println!("  report: {}", dir.join("report.json").display());
    let dir = a.output.join("upres");
    let mut r = super::upres::Resolved::embedded(crate::upres::params::Params::default());
    r.outputs.output = Some(dir.display().to_string());
    r.outputs.preview = true;
    let t = std::time::Instant::now();
    let report = super::upres::run_resolved(&r)?;
    let last = report
        .frames
        .last()
        .map(|f| f["stats"]["surface_points"].clone());
    println!(
        "upres: embedded double_drop frames 4-11 (20321 FLIP particles, λc = 1/32): {} surface points in the last frame; {:.1} s",
        last.unwrap_or_default(),
        t.elapsed().as_secs_f64()
    );
    println!("  surfaces, displaced points, previews: {}", dir.display());
    let dir = a.output.join("smoke");
    let t = std::time::Instant::now();
    super::smoke::run(super::smoke::Args {
        command: None,
        sim: Box::new(super::smoke::SimArgs {
            output: Some(dir.clone()),
            preview: true,
            ..Default::default()
        }),
    })?;
    println!(
        "smoke: embedded 3D plume (configs/smoke-plume.json, 2 layers, φ = 1/4, bases around particles); {:.1} s",
        t.elapsed().as_secs_f64()
    );
    println!("  particle caches, previews: {}", dir.display());
    Ok(())
}
