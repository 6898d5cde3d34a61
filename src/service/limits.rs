//! What one request may ask for beyond the format checks: the defaults the README documents,
//! which operators may change (settings `max_samples`, `max_frames_per_job`,
//! `max_sigma_translation`, `max_map_frames`) up to the ceilings the core itself refuses beyond
//! ([`crate::labelling::spec::MAX_SAMPLES`] and the rest: a stored spec above them could not
//! run). Checked at submission, where a refusal is INVALID_ARGUMENT naming the field, the limit
//! and the setting that raises it.

use crate::evaluation::MAX_MAP_FRAMES;
use crate::labelling::LabelSpec;
use crate::labelling::spec::{MAX_SAMPLES, MAX_SIGMA_TRANSLATION};

/// Most frames one labelling job may cover, whatever the settings.
pub const MAX_FRAMES_PER_JOB: usize = 10_000_000;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Monte Carlo samples per label (each one ICP run and 48 stored bytes).
    pub samples: usize,
    /// Frames per labelling job (after the stride).
    pub frames_per_job: usize,
    /// The translation σ's of the initial-pose perturbation, metres.
    pub sigma_translation: f64,
    /// Previous scans in an evaluation's odometry map.
    pub map_frames: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            samples: 10_000,
            frames_per_job: 100_000,
            sigma_translation: 100.0,
            map_frames: 100,
        }
    }
}

fn refuse(what: String, setting: &str) -> String {
    format!("{what} (this server's {setting}; an operator may raise it)")
}

impl Limits {
    /// The ceilings themselves (the CLI's local runs, which no setting limits).
    pub fn ceilings() -> Limits {
        Limits {
            samples: MAX_SAMPLES,
            frames_per_job: MAX_FRAMES_PER_JOB,
            sigma_translation: MAX_SIGMA_TRANSLATION,
            map_frames: MAX_MAP_FRAMES,
        }
    }

    /// Each limit positive and within its ceiling (the settings check).
    pub fn validate(&self) -> Result<(), String> {
        let c = Limits::ceilings();
        let checks = [
            (
                "max_samples",
                self.samples >= 2 && self.samples <= c.samples,
                format!("2..={}", c.samples),
            ),
            (
                "max_frames_per_job",
                self.frames_per_job >= 1 && self.frames_per_job <= c.frames_per_job,
                format!("1..={}", c.frames_per_job),
            ),
            (
                "max_sigma_translation",
                self.sigma_translation > 0.0 && self.sigma_translation <= c.sigma_translation,
                format!("(0, {}] m", c.sigma_translation),
            ),
            (
                "max_map_frames",
                self.map_frames >= 1 && self.map_frames <= c.map_frames,
                format!("1..={}", c.map_frames),
            ),
        ];
        match checks.into_iter().find(|(_, ok, _)| !ok) {
            Some((key, _, range)) => Err(format!("{key} must be in {range}")),
            None => Ok(()),
        }
    }

    /// A label spec's samples and σ's (the spec already passed its own check).
    pub fn check_label(&self, label: &LabelSpec) -> Result<(), String> {
        if label.samples > self.samples {
            return Err(refuse(
                format!("samples must be ≤ {}, got {}", self.samples, label.samples),
                "max_samples",
            ));
        }
        for (axis, s) in ["x", "y", "z"].iter().zip(label.sigma) {
            if s > self.sigma_translation {
                return Err(refuse(
                    format!(
                        "sigma.{axis} must be ≤ {} m, got {s}",
                        self.sigma_translation
                    ),
                    "max_sigma_translation",
                ));
            }
        }
        Ok(())
    }

    pub fn check_frames(&self, frames: u64, what: &str) -> Result<(), String> {
        if frames > self.frames_per_job as u64 {
            return Err(refuse(
                format!(
                    "{what} are {frames} frames: at most {} per job (split it, or raise the \
                     stride)",
                    self.frames_per_job
                ),
                "max_frames_per_job",
            ));
        }
        Ok(())
    }

    pub fn check_map_frames(&self, map_frames: usize) -> Result<(), String> {
        if map_frames > self.map_frames {
            return Err(refuse(
                format!("map_frames must be ≤ {}, got {map_frames}", self.map_frames),
                "max_map_frames",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labelling::Scenario;

    #[test]
    fn the_defaults_refuse_what_a_wider_setting_accepts() {
        let mut label = LabelSpec::new(Scenario::Slam);
        label.samples = 20_000;
        label.validate().unwrap();
        let refused = Limits::default().check_label(&label).unwrap_err();
        assert!(
            refused.contains("samples must be ≤ 10000, got 20000"),
            "{refused}"
        );
        assert!(refused.contains("max_samples"), "{refused}");
        let wide = Limits {
            samples: 50_000,
            ..Limits::default()
        };
        wide.validate().unwrap();
        wide.check_label(&label).unwrap();

        label.sigma[1] = 150.0;
        let refused = wide.check_label(&label).unwrap_err();
        assert!(refused.contains("sigma.y must be ≤ 100 m"), "{refused}");
        Limits {
            sigma_translation: 200.0,
            ..wide
        }
        .check_label(&label)
        .unwrap();

        assert!(
            Limits::default()
                .check_frames(100_001, "frames 0..100001")
                .is_err()
        );
        Limits::default().check_frames(100_000, "frames").unwrap();
        assert!(
            Limits::default()
                .check_map_frames(101)
                .unwrap_err()
                .contains("max_map_frames")
        );
    }

    #[test]
    fn limits_stay_within_the_ceilings() {
        Limits::default().validate().unwrap();
        Limits::ceilings().validate().unwrap();
        let over = Limits {
            samples: MAX_SAMPLES + 1,
            ..Limits::default()
        };
        assert!(
            over.validate()
                .unwrap_err()
                .contains("max_samples must be in 2..=")
        );
        let zero = Limits {
            sigma_translation: 0.0,
            ..Limits::default()
        };
        assert!(
            zero.validate()
                .unwrap_err()
                .contains("max_sigma_translation")
        );
        let map = Limits {
            map_frames: MAX_MAP_FRAMES + 1,
            ..Limits::default()
        };
        assert!(map.validate().unwrap_err().contains("max_map_frames"));
    }
}
