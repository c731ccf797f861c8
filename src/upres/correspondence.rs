//! Coarse-particle displacements between two frames, the input of the surface-point
//! advection of §2.3.1 (Eq. 2.4). The thesis reads displacements off its own simulator; from
//! files we use the per-particle velocity when present (displacement = v·Δt), else match particles by `id`, else by index when the
//! count is unchanged; otherwise stop and say which attribute to export. Particles that
//! are new or deleted contribute no displacement.

use crate::io::particles::ParticleFrame;
use crate::math::Real;
use std::collections::HashMap;

/// How the two frames were matched.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Matching {
    Velocity,
    Id,
    Index,
}

/// Per particle of the previous frame: its displacement to the current frame, or
/// `None` when it has no counterpart (deleted).
#[derive(Clone, Debug, PartialEq)]
pub struct Displacements {
    pub matching: Matching,
    pub of_previous: Vec<Option<[Real; 3]>>,
}

/// Why two frames cannot be matched (the caller adds file and frame).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MatchError {
    #[error(
        "particle count changed ({previous} → {current}) and the files have neither velocities \
         (vx, vy, vz) nor ids (id): export one of them from the solver"
    )]
    NoCorrespondence { previous: usize, current: usize },
    #[error("id {0} appears twice in one frame")]
    DuplicateId(u64),
}

/// Displacements from `previous` to `current`, `dt` the time between them (in the
/// velocity's time unit).
pub fn displacements(
    previous: &ParticleFrame,
    current: &ParticleFrame,
    dt: Real,
) -> Result<Displacements, MatchError> {
    if let Some(v) = &previous.velocities {
        // Velocities at the start of the step carry each particle forward (Eq. 2.4 uses
        // the coarse motion over the frame).
        let of_previous = v
            .iter()
            .map(|v| Some([v[0] * dt, v[1] * dt, v[2] * dt]))
            .collect();
        return Ok(Displacements {
            matching: Matching::Velocity,
            of_previous,
        });
    }
    if let (Some(pid), Some(cid)) = (&previous.ids, &current.ids) {
        let mut index = HashMap::with_capacity(cid.len());
        for (i, id) in cid.iter().enumerate() {
            if index.insert(*id, i).is_some() {
                return Err(MatchError::DuplicateId(*id));
            }
        }
        let mut seen = std::collections::HashSet::with_capacity(pid.len());
        let mut of_previous = Vec::with_capacity(pid.len());
        for (p, id) in previous.positions.iter().zip(pid) {
            if !seen.insert(*id) {
                return Err(MatchError::DuplicateId(*id));
            }
            of_previous.push(index.get(id).map(|&j| sub(current.positions[j], *p)));
        }
        return Ok(Displacements {
            matching: Matching::Id,
            of_previous,
        });
    }
    if previous.len() == current.len() {
        let of_previous = previous
            .positions
            .iter()
            .zip(&current.positions)
            .map(|(p, c)| Some(sub(*c, *p)))
            .collect();
        return Ok(Displacements {
            matching: Matching::Index,
            of_previous,
        });
    }
    Err(MatchError::NoCorrespondence {
        previous: previous.len(),
        current: current.len(),
    })
}

fn sub(a: [Real; 3], b: [Real; 3]) -> [Real; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(pos: &[[Real; 3]], vel: Option<&[[Real; 3]]>, ids: Option<&[u64]>) -> ParticleFrame {
        ParticleFrame {
            positions: pos.to_vec(),
            velocities: vel.map(|v| v.to_vec()),
            ids: ids.map(|i| i.to_vec()),
            ages: None,
        }
    }

    #[test]
    fn velocity_wins_and_scales_with_dt() {
        let a = frame(
            &[[0.0; 3], [1.0, 0.0, 0.0]],
            Some(&[[1.0, 2.0, 3.0], [0.0, -1.0, 0.0]]),
            Some(&[7, 8]),
        );
        let b = frame(&[[5.0; 3]], None, Some(&[8]));
        let d = displacements(&a, &b, 0.5).unwrap();
        assert_eq!(d.matching, Matching::Velocity);
        assert_eq!(
            d.of_previous,
            vec![Some([0.5, 1.0, 1.5]), Some([0.0, -0.5, 0.0])]
        );
    }

    #[test]
    fn ids_match_across_reordering_and_deletion() {
        let a = frame(
            &[[0.0; 3], [1.0, 1.0, 1.0], [2.0, 0.0, 0.0]],
            None,
            Some(&[10, 20, 30]),
        );
        // 20 deleted, 40 new, order changed.
        let b = frame(
            &[[2.5, 0.0, 0.0], [9.0; 3], [0.0, 0.25, 0.0]],
            None,
            Some(&[30, 40, 10]),
        );
        let d = displacements(&a, &b, 1.0).unwrap();
        assert_eq!(d.matching, Matching::Id);
        assert_eq!(
            d.of_previous,
            vec![Some([0.0, 0.25, 0.0]), None, Some([0.5, 0.0, 0.0])]
        );
    }

    #[test]
    fn index_when_counts_match_else_a_clear_error() {
        let a = frame(&[[0.0; 3], [1.0; 3]], None, None);
        let b = frame(&[[0.0, 1.0, 0.0], [1.0, 1.0, 2.0]], None, None);
        let d = displacements(&a, &b, 1.0).unwrap();
        assert_eq!(d.matching, Matching::Index);
        assert_eq!(
            d.of_previous,
            vec![Some([0.0, 1.0, 0.0]), Some([0.0, 0.0, 1.0])]
        );
        let c = frame(&[[0.0; 3]], None, None);
        let e = displacements(&a, &c, 1.0).unwrap_err();
        assert_eq!(
            e,
            MatchError::NoCorrespondence {
                previous: 2,
                current: 1
            }
        );
        let msg = e.to_string();
        assert!(msg.contains("vx, vy, vz") && msg.contains("id"), "{msg}");
    }

    #[test]
    fn duplicate_ids_are_refused() {
        let a = frame(&[[0.0; 3], [1.0; 3]], None, Some(&[1, 1]));
        let b = frame(&[[0.0; 3]], None, Some(&[1]));
        assert_eq!(
            displacements(&a, &b, 1.0).unwrap_err(),
            MatchError::DuplicateId(1)
        );
    }

    #[test]
    fn double_drop_frames_match_by_index() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/upres/double_drop");
        let (f0, f1) = (dir.join("frame_0004.ply"), dir.join("frame_0005.ply"));
        let a = crate::io::particles::read_particles(&f0).unwrap();
        let b = crate::io::particles::read_particles(&f1).unwrap();
        let d = displacements(&a, &b, 1.0).unwrap();
        assert_eq!(d.matching, Matching::Index);
        // Frames 4 → 5: the pool is at rest and the drop falls rigidly, 1.48 coarse cells
        // (λc = 1/32) in the frame. A wrong matching would move the median particle by a
        // good part of the tank.
        let mut len: Vec<Real> = d
            .of_previous
            .iter()
            .flatten()
            .map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() * 32.0)
            .collect();
        len.sort_by(Real::total_cmp);
        let (median, max) = (len[len.len() / 2], len[len.len() - 1]);
        assert!(median < 1e-3, "median displacement {median} λc");
        assert!(max > 1.4 && max < 1.5, "largest displacement {max} λc");
    }
}
