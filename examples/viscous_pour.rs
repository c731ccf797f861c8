//! Writes the small procedural "viscous pour" sequence of tests/fixtures/upres/viscous_pour:
//! a rope of particles fed from a nozzle, falling onto a floor where it folds back and forth
//! and piles up (kinematics only, no fluid solver), one binary PLY per frame with
//! `x, y, z, id`: `cargo run --release --example viscous_pour -- OUT_DIR`.
//!
//! The rope is a chain of cross-sections (7 particles: a centre and a hexagon of radius
//! `R`) every `DS` of arc length. Arc length `s` is counted from the tip, so a cross-section
//! keeps its id for ever and new ones appear at the nozzle. A point `σ = L(t) − s` below
//! the nozzle falls straight while `σ < H`, bending towards the pile's contact point; past
//! that it lies on the floor along `x = A·sin(q/A)` (q = σ − H), rising by one rope
//! diameter per fold, and is squeezed along the fold as it lands (the rope compresses).

use std::io::Write;
use std::path::PathBuf;

const H: f64 = 0.45; // nozzle height above the floor
const R: f64 = 0.025; // rope cross-section radius (= λc/2 with λc = 0.05)
const DS: f64 = 0.025; // arc length between cross-sections
const A: f64 = 0.12; // fold amplitude
const FEED: f64 = 0.1; // fed length per frame
const L0: f64 = 0.25; // length out of the nozzle at frame 0
const FRAMES: usize = 16;

/// Centre line at distance σ from the nozzle, for a rope of total length `l`.
fn centre(sigma: f64, l: f64) -> [f64; 3] {
    let contact = |q: f64| {
        let th = q / A;
        [
            A * th.sin(),
            0.01 * th,
            R + 2.0 * R * th / std::f64::consts::PI,
        ]
    };
    let q_top = (l - H).max(0.0);
    if sigma < H {
        let top = contact(q_top);
        let f = sigma / H;
        let floor_z = if l > H { top[2] } else { 0.0 };
        [
            top[0] * f * f,
            top[1] * f * f,
            H + R - f * (H + R - floor_z.max(R)),
        ]
    } else {
        // Laid-down rope: the part that landed first is compressed most (0.75 of its length).
        let q = q_top - (sigma - H);
        let age = (q_top - q).min(0.5) / 0.5;
        contact(q * (1.0 - 0.25 * age))
    }
}

fn main() -> std::io::Result<()> {
    let out = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "viscous_pour".into()),
    );
    std::fs::create_dir_all(&out)?;
    for frame in 0..FRAMES {
        let l = L0 + FEED * frame as f64;
        let slices = (l / DS).floor() as usize;
        let mut pts: Vec<([f64; 3], u32)> = Vec::new();
        for k in 0..=slices {
            let s = k as f64 * DS;
            let sigma = l - s;
            let c = centre(sigma, l);
            let c2 = centre(sigma + 0.01, l);
            let mut t = [c[0] - c2[0], c[1] - c2[1], c[2] - c2[2]];
            let tn = (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt().max(1e-12);
            t.iter_mut().for_each(|v| *v /= tn);
            // Frame perpendicular to t.
            let a = if t[1].abs() < 0.9 {
                [0.0, 1.0, 0.0]
            } else {
                [1.0, 0.0, 0.0]
            };
            let mut n1 = [
                a[1] * t[2] - a[2] * t[1],
                a[2] * t[0] - a[0] * t[2],
                a[0] * t[1] - a[1] * t[0],
            ];
            let nn = (n1[0] * n1[0] + n1[1] * n1[1] + n1[2] * n1[2]).sqrt();
            n1.iter_mut().for_each(|v| *v /= nn);
            let n2 = [
                t[1] * n1[2] - t[2] * n1[1],
                t[2] * n1[0] - t[0] * n1[2],
                t[0] * n1[1] - t[1] * n1[0],
            ];
            let id0 = (k * 7) as u32;
            pts.push((c, id0));
            for m in 0..6 {
                let ph = std::f64::consts::TAU * m as f64 / 6.0 + 0.5 * k as f64;
                let (u, v) = (R * ph.cos(), R * ph.sin());
                let p = [
                    c[0] + u * n1[0] + v * n2[0],
                    c[1] + u * n1[1] + v * n2[1],
                    (c[2] + u * n1[2] + v * n2[2]).max(0.5 * R),
                ];
                pts.push((p, id0 + 1 + m as u32));
            }
        }
        let path = out.join(format!("frame_{frame:04}.ply"));
        let mut f = std::io::BufWriter::new(std::fs::File::create(&path)?);
        write!(
            f,
            "ply\nformat binary_little_endian 1.0\ncomment iterfx example viscous_pour frame {frame}\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uint id\nend_header\n",
            pts.len()
        )?;
        for (p, id) in &pts {
            for v in p {
                f.write_all(&(*v as f32).to_le_bytes())?;
            }
            f.write_all(&id.to_le_bytes())?;
        }
        println!("{}: {} particles", path.display(), pts.len());
    }
    Ok(())
}
