//! `iterfx smoke`: model-reduced smoke with local bases (thesis ch. 3). So far only
//! `smoke basis`, which derives a basis template from its constraints (§3.4), tabulates it
//! and prints the weights and the measured properties (see `crate::smoke::measure`).

use crate::pipeline::usage;
use crate::smoke::basis::{Axis, Basis2, Ratio};
use crate::smoke::constraints::{Solution, FREE, HARMONICS};
use crate::smoke::measure::{measure_2d, measure_3d, LatticeOverlaps, Properties2, Properties3};
use crate::smoke::template::{Template2, Template3, DEFAULT_CELLS, MAX_CELLS};
use anyhow::{Context, Result};
use serde_json::{json, Map, Value};
use std::fmt::Write as _;
use std::io::Write as _;

/// Model-reduced smoke with local divergence-free bases (thesis ch. 3).
///
/// The simulation itself is not implemented yet; `smoke basis` derives and checks the
/// basis templates it will use.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    pub command: Option<SmokeCommand>,
}

#[derive(clap::Subcommand, Debug)]
pub enum SmokeCommand {
    /// Derive a basis template from its constraints (§3.4: Eqs. 3.8, 3.11, 3.12; all 8
    /// roots, min-norm real one), tabulate it, and print its weights and measured
    /// properties (divergence, boundary values, norm, overlaps at φ = 1/2 and 1/4).
    Basis(BasisArgs),
}

/// Flags of `iterfx smoke basis`.
#[derive(clap::Args, Debug)]
pub struct BasisArgs {
    /// Anisotropy ratio of Table 3.1, read as the support aspect x:y (notes/smoke-basis.md
    /// erratum 1): 1:1 is k = (1,1), 2:1 is k = (1,2), 4:1 is k = (1,4). Any X:Y with
    /// sides up to 64 is accepted.
    #[arg(long, default_value = "1:1", value_name = "X:Y")]
    pub ratio: Ratio,
    /// 2: the 2D template. 3: also the x-, y- and z-aligned triplet at k = (k_x, k_y, 1),
    /// extruded with the corrected Eq. 3.16 prefactor √(8k/3).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u8).range(2..=3))]
    pub dim: u8,
    /// Cells per axis of the tabulated template grid (a multiple of 4, 8..=512). The
    /// tabulation error falls as cells⁻⁵ (≈ 1e-9 relative at the default); memory grows
    /// as cells² (≈ 10 MB at the default, 170 MB at 512).
    #[arg(long, default_value_t = DEFAULT_CELLS, value_name = "N")]
    pub grid: usize,
    /// Print JSON on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> Result<()> {
    match args.command {
        Some(SmokeCommand::Basis(a)) => basis(&a),
        None => Err(usage(
            "smoke simulation is not implemented yet (issue 4); try `iterfx smoke basis --ratio 2:1 --json`",
        )),
    }
}

/// Interior samples per axis for the measured divergence (2D and 3D).
const SAMPLES_2D: usize = 101;
const SAMPLES_3D: usize = 21;

fn basis(a: &BasisArgs) -> Result<()> {
    if !(8..=MAX_CELLS).contains(&a.grid) || !a.grid.is_multiple_of(4) {
        return Err(usage(format!(
            "--grid must be a multiple of 4 in 8..={MAX_CELLS}, got {}",
            a.grid
        )));
    }
    let k = a.ratio.k_hat();
    let (b, sols) = Basis2::derive_all(k)
        .with_context(|| format!("deriving the ({}) basis template", a.ratio))?;
    let table = Template2::new(b.clone(), a.grid).context("tabulating the template")?;
    let props = measure_2d(&table, SAMPLES_2D);
    let triplet: Vec<Properties3> = if a.dim == 3 {
        Axis::ALL
            .iter()
            .map(|&axis| {
                Template3::derive(axis, [k[0], k[1], 1], a.grid)
                    .map(|t| measure_3d(&t, SAMPLES_3D))
                    .with_context(|| format!("the {}-aligned 3D template", axis.name()))
            })
            .collect::<Result<_>>()?
    } else {
        Vec::new()
    };
    let text = if a.json {
        let v = to_json(a, &b, &sols, &props, &triplet)?;
        serde_json::to_string_pretty(&v)? + "\n"
    } else {
        table_text(a, &b, &sols, &props, &triplet)
    };
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        // A closed pipe (`… | head`) is the reader's choice, not a failure.
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e).context("writing to stdout"),
        _ => Ok(()),
    }
}

fn to_json(
    a: &BasisArgs,
    b: &Basis2,
    sols: &[Solution],
    props: &Properties2,
    triplet: &[Properties3],
) -> Result<Value> {
    let mut weights = Map::new();
    for ((ax, ay), w) in b.weights().entries() {
        weights.insert(format!("{ax},{ay}"), json!(w));
    }
    let free_names = FREE.map(|i| format!("{},{}", HARMONICS[i / 3], HARMONICS[i % 3]));
    let solutions: Vec<Value> = sols
        .iter()
        .map(|s| {
            let mut free = Map::new();
            for (n, name) in free_names.iter().enumerate() {
                free.insert(name.clone(), json!([s.free[n].re, s.free[n].im]));
            }
            json!({
                "real": s.real.is_some(),
                "norm_h": s.real.map(|r| r.1),
                "free_weights": free,
                "residual": s.residual,
            })
        })
        .collect();
    let mut v = json!({
        "ratio": a.ratio.to_string(),
        "dim": a.dim,
        "k": b.k(),
        "weights": weights,
        "norm_h": b.norm_h(),
        "solutions": solutions,
        "real_solutions": sols.iter().filter(|s| s.real.is_some()).count(),
        "tabulated": serde_json::to_value(props)?,
    });
    if !triplet.is_empty() {
        v["triplet"] = serde_json::to_value(triplet)?;
    }
    Ok(v)
}

fn lattice_line(o: &LatticeOverlaps) -> String {
    let min = o
        .min_abs_non_orthogonal
        .map_or_else(|| "-".to_string(), |v| format!("{v:.3e}"));
    format!(
        "φ = {}: {} neighbours overlap, {} orthogonal (max |⟨b₀,b_c⟩| same colour {:.1e}), \
         smallest non-zero {min}; {} colour group(s){}{}",
        o.phi,
        o.neighbours,
        o.orthogonal,
        o.max_abs_same_colour,
        o.colours,
        if o.colours_sufficient {
            ", sufficient"
        } else {
            ", NOT sufficient"
        },
        if o.colours_necessary {
            ", necessary"
        } else {
            ", not necessary"
        },
    )
}

fn table_text(
    a: &BasisArgs,
    b: &Basis2,
    sols: &[Solution],
    p: &Properties2,
    triplet: &[Properties3],
) -> String {
    let mut text = String::new();
    // Writing to a String cannot fail.
    macro_rules! line {
        ($($t:tt)*) => { let _ = writeln!(text, $($t)*); };
    }
    let k = b.k();
    let nreal = sols.iter().filter(|s| s.real.is_some()).count();
    line!(
        "basis ({}), k = ({}, {}): min-norm real root of {} ({} real)",
        a.ratio,
        k[0],
        k[1],
        sols.len(),
        nreal
    );
    for ((ax, ay), w) in b.weights().entries() {
        line!("  w({ax},{ay}) = {w:+.12}");
    }
    line!("  ‖h‖  = {:.12}", b.norm_h());
    let norms: Vec<String> = sols
        .iter()
        .filter_map(|s| s.real.map(|r| format!("{:.6}", r.1)))
        .collect();
    line!("  ‖h‖ of the real roots: {}", norms.join(", "));
    line!("tabulated on {0} × {0} cells:", p.cells);
    line!(
        "  ‖b‖ = {:.12}; max |div b| {:.1e} (finite differences {:.1e}, of max |∇b| {:.1})",
        p.norm,
        p.max_divergence,
        p.max_divergence_fd,
        p.max_gradient
    );
    line!(
        "  on ∂S: max |b| {:.1e}, max |∇b| {:.1e}; max tabulation error {:.1e}",
        p.boundary_max,
        p.boundary_max_gradient,
        p.max_tabulation_error
    );
    line!("  {}", lattice_line(&p.overlaps_phi_half));
    line!("  {}", lattice_line(&p.overlaps_phi_quarter));
    for t in triplet {
        line!(
            "{}-aligned 3D, k = ({}, {}, {}), prefactor √(8k/3) = {:.6}, ‖h₃D‖ = {:.8}: ‖b‖ = {:.12}, \
             max |div b| {:.1e} (FD {:.1e} of {:.1}), max |b| on faces {:.1e}",
            t.axis,
            t.k[0],
            t.k[1],
            t.k[2],
            t.prefactor,
            t.norm_h3d,
            t.norm,
            t.max_divergence,
            t.max_divergence_fd,
            t.max_gradient,
            t.boundary_max
        );
    }
    text
}
