//! Writes the training dataset of DESIGN §5: one directory with
//!
//! | file | content |
//! |---|---|
//! | `points.npy` | `<f4` [M, N, 3]: each row's scan through [`Preprocess::apply`] (sensor frame, m) |
//! | `covariance.npy` | `<f8` [M, 6, 6]: the Monte Carlo label Y_k (m², m·rad, rad²; ξ = [ρ; φ]) |
//! | `hessian_covariance.npy` | `<f8` [M, 6, 6]: the Censi σ̂²H⁻¹ baseline at the reference pose |
//! | `samples.npy` | `<f8` [M, S, 6]: the Monte Carlo samples ξ_i of each label in sample order; S is the largest sample count, a row with fewer has NaN after its `sample_count` samples |
//! | `inliers.npy` | `\|u1` [M, S]: 1 where sample i is an inlier by the model-free rule of DESIGN §4 ([`crate::icp::is_inlier`]), 0 otherwise and in the padding |
//! | `self_hessian_covariance.npy` | `<f8` [M, 6, 6]: the scan-only H_self⁻¹ baseline (unscaled) |
//! | `scan_prior_cholesky.npy` | `<f4` [M, 6, 6]: chol P of each row's raw scan, the scan prior a v2 model takes as its second input ([`crate::icp::ScanAnalysis`], the function the server runs) |
//! | `index.json` | array, row m: `{job_id, sequence, frame, split, scenario, sample_count, outlier_fraction}` |
//! | `manifest.json` | [`Manifest`]: preprocessing, label specs with their jobs, counts, conventions |
//!
//! **Row order.** Rows are sorted by (job id, sequence name, scenario name, frame); row m of every
//! array is entry m of `index.json`. The same (job, sequence, scenario, frame) twice is an error.
//!
//! **Splits** (DESIGN §4: each sequence 70/20/10 into consecutive train/test/val). Per (sequence,
//! scenario) group, over the group's distinct frames in increasing order: with n frames and
//! b₁ = round(0.7·n), b₂ = round(0.9·n) (halves round up, computed exactly as ⌊(7n+5)/10⌋ and
//! ⌊(9n+5)/10⌋), the frames of rank r < b₁ are train, b₁ ≤ r < b₂ test, the rest val. So 10
//! frames give 7/2/1, 1 frame is train, 2 give 1/1/0. Rows of several jobs that share a frame of
//! the same group get that frame's split, so a scan never sits in two splits.
//!
//! **All or nothing.** Everything is written into the sibling `<out>.partial-<pid>` and renamed to
//! `out` at the end; on any error (or panic) the partial directory is removed. An existing
//! non-empty `out` is refused, never overwritten.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::npy::{Dtype, NpyError, NpyWriter, write_f32, write_f64, write_u8};
use crate::cloud::io::FormatError;
use crate::cloud::io::sequence::Sequence;
use crate::geometry::{Cov6, Tangent};
use crate::icp::ScanAnalysis;
use crate::labelling::{LabelSpec, Scenario};
use crate::model::{Preprocess, PreprocessError};

/// Version of the directory layout and manifest, bumped on any incompatible change.
/// 3 (issue 15): `inliers.npy`, `self_hessian_covariance.npy`, `outlier_fraction` per index entry
/// and the manifest's `label_definitions`.
pub const FORMAT_VERSION: u32 = 3;

/// Version of the definitions in [`LabelDefinitions`] (the inlier rule, the self-Hessian),
/// bumped whenever either changes meaning.
pub const LABEL_DEFINITIONS_VERSION: u32 = 1;

/// One labelled frame to export.
#[derive(Debug, Clone)]
pub struct ExportRow {
    pub job_id: i64,
    /// The sequence's name, recorded in `index.json` (one name per directory).
    pub sequence: String,
    pub sequence_dir: PathBuf,
    pub scenario: Scenario,
    /// Scan index in the sequence (sorted file order).
    pub frame: usize,
    /// Monte Carlo label Y_k, sensor frame, translation first.
    pub covariance: Cov6,
    /// Censi-style σ̂²H⁻¹ at the reference pose.
    pub hessian_covariance: Cov6,
    /// The Monte Carlo samples ξ_i behind `covariance`, in sample order (at least one).
    pub samples: Vec<Tangent>,
    /// The inlier flag of each sample (one per sample).
    pub inliers: Vec<bool>,
    /// The scan-only H_self⁻¹.
    pub self_hessian_covariance: Cov6,
    /// The spec the label was made with (its scenario must be `scenario`).
    pub label_spec: LabelSpec,
}

/// What [`export`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExportSummary {
    pub rows: usize,
    pub train: usize,
    pub test: usize,
    pub val: usize,
    pub out: PathBuf,
}

/// The consecutive split a row belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Test,
    Val,
}

/// `(b₁, b₂)` for a group of `n` frames: ranks `< b₁` train, `< b₂` test, the rest val
/// (b₁ = round(0.7 n), b₂ = round(0.9 n), halves up).
pub fn split_bounds(n: usize) -> (usize, usize) {
    ((7 * n + 5) / 10, (9 * n + 5) / 10)
}

fn split_of(rank: usize, n: usize) -> Split {
    let (b1, b2) = split_bounds(n);
    if rank < b1 {
        Split::Train
    } else if rank < b2 {
        Split::Test
    } else {
        Split::Val
    }
}

/// `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always `"scancov-dataset"`.
    pub format: String,
    pub format_version: u32,
    /// `scancov <version>`.
    pub created_by: String,
    pub rows: usize,
    pub splits: SplitCounts,
    pub split_rule: String,
    pub row_order: String,
    /// The preprocessing every row of `points.npy` went through; a model trained on this set
    /// declares the same in its metadata ([`Preprocess::to_metadata`]).
    pub preprocess: Preprocess,
    /// Each distinct labelling spec with the jobs whose rows used it, in order of first use.
    pub label_specs: Vec<SpecUse>,
    /// Source job ids, ascending.
    pub job_ids: Vec<i64>,
    /// Each sequence, in row order of first appearance.
    pub sequences: Vec<SequenceEntry>,
    pub files: Files,
    pub conventions: Conventions,
    pub label_definitions: LabelDefinitions,
}

/// What `inliers.npy`, `outlier_fraction` and `self_hessian_covariance.npy` mean (DESIGN §4),
/// with the thresholds of the dataset's label spec.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelDefinitions {
    pub version: u32,
    pub inlier_rule: String,
    /// λ/λ_max at or above which a direction of the range-scaled reference Hessian is constrained.
    pub degeneracy_ratio: f64,
    /// Thresholds on the constrained part (m, rad).
    pub converged_translation: f64,
    pub converged_rotation: f64,
    pub outlier_fraction: String,
    pub self_hessian_rule: String,
    #[serde(default)]
    pub scan_prior_rule: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct SplitCounts {
    pub train: usize,
    pub test: usize,
    pub val: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpecUse {
    pub job_ids: Vec<i64>,
    pub spec: LabelSpec,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SequenceEntry {
    pub name: String,
    pub dir: PathBuf,
    pub rows: usize,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ArrayFile {
    pub file: String,
    pub dtype: String,
    pub shape: Vec<usize>,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Files {
    pub points: ArrayFile,
    pub covariance: ArrayFile,
    pub hessian_covariance: ArrayFile,
    pub samples: ArrayFile,
    pub inliers: ArrayFile,
    pub self_hessian_covariance: ArrayFile,
    /// Absent in datasets exported before the scan prior (still format 3: the file is additive).
    #[serde(default)]
    pub scan_prior_cholesky: Option<ArrayFile>,
    pub index: String,
}

/// The conventions of DESIGN §3, spelled out for whoever reads the arrays.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Conventions {
    pub frame: String,
    pub units: String,
    pub tangent: String,
    pub perturbation: String,
    pub layout: String,
    pub covariance: String,
    pub hessian_covariance: String,
    pub samples: String,
}

impl Conventions {
    fn current() -> Self {
        Conventions {
            frame: "sensor: points and covariances are in the sensor frame of each row's scan"
                .into(),
            units: "SI: points in m; covariance blocks in m² (translation), m·rad (cross), rad² \
                    (rotation)"
                .into(),
            tangent: "xi = [rho_x, rho_y, rho_z, phi_x, phi_y, phi_z]: translation first, then \
                      rotation"
                .into(),
            perturbation: "right (body frame): T_hat = T_ref * Exp(xi), xi = Log(T_ref^-1 T_hat)"
                .into(),
            layout: "C order (row-major): covariance[m, i, j] is entry (i, j) of row m".into(),
            covariance: "Monte Carlo label Y_k = 1/(n-1) sum xi_i xi_i^T about the reference pose \
                         (paper Algorithm 1)"
                .into(),
            hessian_covariance: "Censi-style sigma^2 H^-1 of point-to-plane ICP at the reference \
                                 pose (baseline)"
                .into(),
            samples:
                "the Monte Carlo samples xi_i of each label, in sample order; rows with fewer \
                      than S samples are padded with NaN after index.json's sample_count"
                    .into(),
        }
    }
}

/// Why an export failed; nothing is left at `out` (or in the partial directory) after one.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("nothing to export: no labelled rows")]
    NoRows,
    #[error("invalid preprocessing parameters: {0}")]
    Preprocessing(String),
    #[error("{}: exists and is not empty; export into a new directory (never overwritten)", .0.display())]
    OutNotEmpty(PathBuf),
    #[error("{}: exists and is not a directory", .0.display())]
    OutNotDir(PathBuf),
    #[error("{}: not a usable output directory name", .0.display())]
    BadOut(PathBuf),
    #[error("job {job_id}, sequence `{sequence}` ({scenario}) frame {frame}: {reason}")]
    BadRow {
        job_id: i64,
        sequence: String,
        scenario: Scenario,
        frame: usize,
        reason: String,
    },
    #[error("sequence names and directories must match one to one: {0}")]
    SequenceNames(String),
    #[error("opening sequence `{sequence}`: {source}")]
    OpenSequence {
        sequence: String,
        source: FormatError,
    },
    #[error("job {job_id}, sequence `{sequence}` frame {frame}: {source}")]
    LoadScan {
        job_id: i64,
        sequence: String,
        frame: usize,
        source: FormatError,
    },
    #[error("job {job_id}, sequence `{sequence}` frame {frame} ({}): {source}", path.display())]
    Preprocess {
        job_id: i64,
        sequence: String,
        frame: usize,
        path: PathBuf,
        source: PreprocessError,
    },
    #[error("{}: {error}", path.display())]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error(transparent)]
    Npy(#[from] NpyError),
    #[error("{}: {error}", path.display())]
    Json {
        path: PathBuf,
        error: serde_json::Error,
    },
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> ExportError + '_ {
    move |error| ExportError::Io {
        path: path.to_path_buf(),
        error,
    }
}

/// One entry of `index.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IndexEntry {
    pub job_id: i64,
    pub sequence: String,
    pub frame: usize,
    pub split: Split,
    pub scenario: Scenario,
    /// How many of the row's `samples.npy` entries are samples (the rest are NaN).
    pub sample_count: usize,
    /// 1 − (inlier samples / sample_count).
    pub outlier_fraction: f64,
}

/// Removes the partial directory unless the export reached its rename.
struct PartialDir {
    path: PathBuf,
    done: bool,
}

impl Drop for PartialDir {
    fn drop(&mut self) {
        if !self.done {
            let _ = fs::remove_dir_all(&self.path);
        }
    }
}

/// Writes the dataset of `rows` into the new directory `out` (see the module documentation for
/// the files, row order, splits and atomicity). `progress(done, total)` is called after each
/// row's points are written. Scans are read and preprocessed in parallel (rayon); the output does
/// not depend on the thread count.
pub fn export(
    rows: &[ExportRow],
    preprocess: &Preprocess,
    out: &Path,
    progress: &dyn Fn(usize, usize),
) -> Result<ExportSummary, ExportError> {
    if rows.is_empty() {
        return Err(ExportError::NoRows);
    }
    preprocess.validate().map_err(ExportError::Preprocessing)?;
    let (parent, partial) = partial_path(out)?;
    check_out(out)?;
    let order = row_order(rows)?;
    check_sequence_names(rows, &order)?;
    let splits = assign_splits(rows);

    // Open each sequence once, in row order.
    let mut sequences: HashMap<&Path, Sequence> = HashMap::new();
    for &i in &order {
        let r = &rows[i];
        if !sequences.contains_key(r.sequence_dir.as_path()) {
            let seq =
                Sequence::open(&r.sequence_dir).map_err(|source| ExportError::OpenSequence {
                    sequence: r.sequence.clone(),
                    source,
                })?;
            sequences.insert(&r.sequence_dir, seq);
        }
    }

    fs::create_dir_all(&parent).map_err(io_err(&parent))?;
    if partial.exists() {
        // Left by a crashed export of a process with our pid: no live process owns it.
        fs::remove_dir_all(&partial).map_err(io_err(&partial))?;
    }
    fs::create_dir(&partial).map_err(io_err(&partial))?;
    let mut guard = PartialDir {
        path: partial.clone(),
        done: false,
    };

    let m = rows.len();
    let priors = write_points(rows, &order, &sequences, preprocess, &partial, progress)?;
    write_f32(
        &partial.join("scan_prior_cholesky.npy"),
        &[m, 6, 6],
        priors.as_flattened(),
    )?;
    let covs = |f: fn(&ExportRow) -> &Cov6| -> Vec<f64> {
        let mut v = Vec::with_capacity(m * 36);
        for &i in &order {
            let c = f(&rows[i]);
            for r in 0..6 {
                for k in 0..6 {
                    v.push(c[(r, k)]);
                }
            }
        }
        v
    };
    write_f64(
        &partial.join("covariance.npy"),
        &[m, 6, 6],
        &covs(|r| &r.covariance),
    )?;
    write_f64(
        &partial.join("hessian_covariance.npy"),
        &[m, 6, 6],
        &covs(|r| &r.hessian_covariance),
    )?;
    let s = max_samples(rows);
    let mut samples = vec![f64::NAN; m * s * 6];
    for (slot, &i) in samples.chunks_exact_mut(s * 6).zip(&order) {
        for (dst, xi) in slot.chunks_exact_mut(6).zip(&rows[i].samples) {
            dst.copy_from_slice(xi.as_slice());
        }
    }
    write_f64(&partial.join("samples.npy"), &[m, s, 6], &samples)?;
    let mut inliers = vec![0u8; m * s];
    for (slot, &i) in inliers.chunks_exact_mut(s).zip(&order) {
        for (dst, &flag) in slot.iter_mut().zip(&rows[i].inliers) {
            *dst = flag as u8;
        }
    }
    write_u8(&partial.join("inliers.npy"), &[m, s], &inliers)?;
    write_f64(
        &partial.join("self_hessian_covariance.npy"),
        &[m, 6, 6],
        &covs(|r| &r.self_hessian_covariance),
    )?;

    let index: Vec<IndexEntry> = order
        .iter()
        .map(|&i| IndexEntry {
            job_id: rows[i].job_id,
            sequence: rows[i].sequence.clone(),
            frame: rows[i].frame,
            split: splits[i],
            scenario: rows[i].scenario,
            sample_count: rows[i].samples.len(),
            outlier_fraction: outlier_fraction(&rows[i].inliers),
        })
        .collect();
    write_json(&partial.join("index.json"), &index)?;
    let manifest = manifest(rows, &order, &index, preprocess);
    write_json(&partial.join("manifest.json"), &manifest)?;

    if out.exists() {
        // Checked empty above; `remove_dir` refuses a directory that filled up meanwhile.
        fs::remove_dir(out).map_err(|_| ExportError::OutNotEmpty(out.to_path_buf()))?;
    }
    fs::rename(&partial, out).map_err(io_err(out))?;
    guard.done = true;
    Ok(ExportSummary {
        rows: m,
        train: manifest.splits.train,
        test: manifest.splits.test,
        val: manifest.splits.val,
        out: out.to_path_buf(),
    })
}

/// `(parent, parent/<name>.partial-<pid>)` for `out`.
fn partial_path(out: &Path) -> Result<(PathBuf, PathBuf), ExportError> {
    let name = out
        .file_name()
        .ok_or_else(|| ExportError::BadOut(out.to_path_buf()))?;
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let mut partial = name.to_os_string();
    partial.push(format!(".partial-{}", std::process::id()));
    let partial = parent.join(partial);
    Ok((parent, partial))
}

fn check_out(out: &Path) -> Result<(), ExportError> {
    match fs::metadata(out) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(io_err(out)(e)),
        Ok(meta) if !meta.is_dir() => Err(ExportError::OutNotDir(out.to_path_buf())),
        Ok(_) => {
            let mut entries = fs::read_dir(out).map_err(io_err(out))?;
            if entries.next().is_some() {
                return Err(ExportError::OutNotEmpty(out.to_path_buf()));
            }
            Ok(())
        }
    }
}

fn bad_row(r: &ExportRow, reason: impl Into<String>) -> ExportError {
    ExportError::BadRow {
        job_id: r.job_id,
        sequence: r.sequence.clone(),
        scenario: r.scenario,
        frame: r.frame,
        reason: reason.into(),
    }
}

/// S of `samples.npy`: the largest sample count of any row.
fn max_samples(rows: &[ExportRow]) -> usize {
    rows.iter().map(|r| r.samples.len()).max().unwrap_or(0)
}

/// Row indices in output order, after checking each row and rejecting duplicates.
fn row_order(rows: &[ExportRow]) -> Result<Vec<usize>, ExportError> {
    for r in rows {
        if r.label_spec.scenario != r.scenario {
            let why = format!("its label spec is for scenario {}", r.label_spec.scenario);
            return Err(bad_row(r, why));
        }
        for (name, c) in [
            ("covariance", &r.covariance),
            ("hessian_covariance", &r.hessian_covariance),
            ("self_hessian_covariance", &r.self_hessian_covariance),
        ] {
            if c.iter().any(|v| !v.is_finite()) {
                return Err(bad_row(r, format!("{name} has a non-finite entry")));
            }
        }
        if r.samples.is_empty() {
            return Err(bad_row(r, "has no Monte Carlo samples"));
        }
        if r.samples.iter().any(|xi| xi.iter().any(|v| !v.is_finite())) {
            return Err(bad_row(r, "a Monte Carlo sample has a non-finite entry"));
        }
        if r.inliers.len() != r.samples.len() {
            let why = format!(
                "{} inlier flags for {} samples",
                r.inliers.len(),
                r.samples.len()
            );
            return Err(bad_row(r, why));
        }
    }
    let key = |r: &ExportRow| (r.job_id, r.sequence.clone(), r.scenario.as_str(), r.frame);
    let mut order: Vec<usize> = (0..rows.len()).collect();
    order.sort_by_key(|&i| key(&rows[i]));
    for w in order.windows(2) {
        if key(&rows[w[0]]) == key(&rows[w[1]]) {
            return Err(bad_row(&rows[w[1]], "appears twice"));
        }
    }
    Ok(order)
}

fn check_sequence_names(rows: &[ExportRow], order: &[usize]) -> Result<(), ExportError> {
    let mut dir_of: HashMap<&str, &Path> = HashMap::new();
    let mut name_of: HashMap<&Path, &str> = HashMap::new();
    for &i in order {
        let (name, dir) = (rows[i].sequence.as_str(), rows[i].sequence_dir.as_path());
        if let Some(d) = dir_of.insert(name, dir).filter(|d| *d != dir) {
            return Err(ExportError::SequenceNames(format!(
                "`{name}` names both {} and {}",
                d.display(),
                dir.display()
            )));
        }
        if let Some(n) = name_of.insert(dir, name).filter(|n| *n != name) {
            return Err(ExportError::SequenceNames(format!(
                "{} is named both `{n}` and `{name}`",
                dir.display()
            )));
        }
    }
    Ok(())
}

/// The split of every row (indexed like `rows`), by the rule of the module documentation.
fn assign_splits(rows: &[ExportRow]) -> Vec<Split> {
    let mut frames: BTreeMap<(&str, &str), BTreeSet<usize>> = BTreeMap::new();
    for r in rows {
        frames
            .entry((r.sequence.as_str(), r.scenario.as_str()))
            .or_default()
            .insert(r.frame);
    }
    let mut split: HashMap<(&str, &str, usize), Split> = HashMap::new();
    for (&(seq, scenario), set) in &frames {
        for (rank, &frame) in set.iter().enumerate() {
            split.insert((seq, scenario, frame), split_of(rank, set.len()));
        }
    }
    rows.iter()
        .map(|r| split[&(r.sequence.as_str(), r.scenario.as_str(), r.frame)])
        .collect()
}

/// Streams `points.npy`, preprocessing rows in parallel chunks and writing them in order.
/// One row's model inputs: its preprocessed points and chol P of its scan prior.
type RowInputs = (Vec<[f32; 3]>, [f32; 36]);

fn write_points(
    rows: &[ExportRow],
    order: &[usize],
    sequences: &HashMap<&Path, Sequence>,
    preprocess: &Preprocess,
    dir: &Path,
    progress: &dyn Fn(usize, usize),
) -> Result<Vec<[f32; 36]>, ExportError> {
    let m = rows.len();
    let mut priors = Vec::with_capacity(m);
    let n = preprocess.num_points;
    let mut w = NpyWriter::create(&dir.join("points.npy"), Dtype::F32, &[m, n, 3])?;
    let chunk = 4 * rayon::current_num_threads().max(1);
    let mut done = 0;
    let mut flat: Vec<f32> = Vec::with_capacity(n * 3);
    for part in order.chunks(chunk) {
        let results: Vec<Result<RowInputs, ExportError>> = part
            .par_iter()
            .map(|&i| {
                let r = &rows[i];
                let seq = &sequences[r.sequence_dir.as_path()];
                let scan = seq
                    .load_scan(r.frame)
                    .map_err(|source| ExportError::LoadScan {
                        job_id: r.job_id,
                        sequence: r.sequence.clone(),
                        frame: r.frame,
                        source,
                    })?;
                let points = preprocess
                    .apply(&scan)
                    .map_err(|source| ExportError::Preprocess {
                        job_id: r.job_id,
                        sequence: r.sequence.clone(),
                        frame: r.frame,
                        path: seq.scans[r.frame].clone(),
                        source,
                    })?;
                Ok((points, ScanAnalysis::of(&scan).prior_cholesky()))
            })
            .collect();
        for result in results {
            let (points, prior) = result?;
            priors.push(prior);
            flat.clear();
            flat.extend(points.iter().flatten());
            w.push_f32(&flat)?;
            done += 1;
            progress(done, m);
        }
    }
    w.finish()?;
    Ok(priors)
}

fn manifest(
    rows: &[ExportRow],
    order: &[usize],
    index: &[IndexEntry],
    preprocess: &Preprocess,
) -> Manifest {
    let mut splits = SplitCounts::default();
    for e in index {
        match e.split {
            Split::Train => splits.train += 1,
            Split::Test => splits.test += 1,
            Split::Val => splits.val += 1,
        }
    }
    let mut specs: Vec<(LabelSpec, BTreeSet<i64>)> = Vec::new();
    let mut sequences: Vec<SequenceEntry> = Vec::new();
    for &i in order {
        let r = &rows[i];
        match specs.iter_mut().find(|(s, _)| *s == r.label_spec) {
            Some((_, jobs)) => {
                jobs.insert(r.job_id);
            }
            None => specs.push((r.label_spec.clone(), BTreeSet::from([r.job_id]))),
        }
        match sequences.iter_mut().find(|s| s.name == r.sequence) {
            Some(s) => s.rows += 1,
            None => sequences.push(SequenceEntry {
                name: r.sequence.clone(),
                dir: r.sequence_dir.clone(),
                rows: 1,
            }),
        }
    }
    let job_ids: BTreeSet<i64> = rows.iter().map(|r| r.job_id).collect();
    let m = rows.len();
    let array = |file: &str, dtype: Dtype, shape: Vec<usize>| ArrayFile {
        file: file.into(),
        dtype: dtype.descr().into(),
        shape,
    };
    Manifest {
        format: "scancov-dataset".into(),
        format_version: FORMAT_VERSION,
        created_by: format!("scancov {}", env!("CARGO_PKG_VERSION")),
        rows: m,
        splits,
        split_rule: "per (sequence, scenario), over its distinct frames in increasing order: the \
                     first round(0.7 n) train, up to round(0.9 n) test, the rest val (halves up)"
            .into(),
        row_order: "sorted by (job_id, sequence, scenario, frame); row m of every array is entry \
                    m of index.json"
            .into(),
        preprocess: preprocess.clone(),
        label_specs: specs
            .into_iter()
            .map(|(spec, jobs)| SpecUse {
                job_ids: jobs.into_iter().collect(),
                spec,
            })
            .collect(),
        job_ids: job_ids.into_iter().collect(),
        sequences,
        files: Files {
            points: array("points.npy", Dtype::F32, vec![m, preprocess.num_points, 3]),
            covariance: array("covariance.npy", Dtype::F64, vec![m, 6, 6]),
            hessian_covariance: array("hessian_covariance.npy", Dtype::F64, vec![m, 6, 6]),
            samples: array("samples.npy", Dtype::F64, vec![m, max_samples(rows), 6]),
            inliers: array("inliers.npy", Dtype::U8, vec![m, max_samples(rows)]),
            self_hessian_covariance: array(
                "self_hessian_covariance.npy",
                Dtype::F64,
                vec![m, 6, 6],
            ),
            scan_prior_cholesky: Some(array("scan_prior_cholesky.npy", Dtype::F32, vec![m, 6, 6])),
            index: "index.json".into(),
        },
        conventions: Conventions::current(),
        label_definitions: LabelDefinitions::of(&rows[order[0]].label_spec),
    }
}

/// 1 − the fraction of true flags (0 for no flags).
pub fn outlier_fraction(inliers: &[bool]) -> f64 {
    if inliers.is_empty() {
        return 0.0;
    }
    1.0 - inliers.iter().filter(|&&f| f).count() as f64 / inliers.len() as f64
}

impl LabelDefinitions {
    /// The definitions with `spec`'s thresholds (the first row's; a dataset of several specs
    /// records each spec in `label_specs`, and the trainer refuses to mix them).
    fn of(spec: &LabelSpec) -> Self {
        LabelDefinitions {
            version: LABEL_DEFINITIONS_VERSION,
            inlier_rule: "sample xi = [rho; phi] is an inlier when |P_c rho| < converged_translation \
                          and |P_c phi| < converged_rotation, P_c projecting (in u = [rho; L phi], L \
                          the RMS range of the inlier scan points) onto the eigenvectors of the \
                          range-scaled reference Hessian S H S, S = diag(I, I/L), with lambda / \
                          lambda_max >= degeneracy_ratio; H is point-to-plane ICP of the scan \
                          against its map at the reference pose"
                .into(),
            degeneracy_ratio: spec.icp.degeneracy_ratio,
            converged_translation: spec.converged_translation,
            converged_rotation: spec.converged_rotation,
            outlier_fraction: "1 - (inlier samples) / sample_count, per row".into(),
            self_hessian_rule: "floored pseudo-inverse (eigenvalues >= 1e-12 lambda_max) of H_self \
                                = sum J_i^T J_i, J_i = [n_i; p_i x n_i] over the scan's own \
                                scan_voxel voxels with PCA normals over normal_neighbours \
                                neighbours, planar points only; unscaled (a baseline fits one \
                                scale s)"
                .into(),
            scan_prior_rule: Some(
                "lower Cholesky factor (row-major, SI) of P = m * the floored pseudo-inverse \
                 (eigenvalues >= 1e-12 lambda_max) of H_self summed over every m-th 0.1 m voxel \
                 of the raw scan (at most 4096 summed; PCA normals over 20 neighbours among all \
                 voxels), diag(100, 100, 100, 1, 1, 1) when fewer than 6 voxels are planar; \
                 what the server computes for a model with the scan_prior_cholesky input"
                    .into(),
            ),
        }
    }
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<(), ExportError> {
    let file = File::create(path).map_err(io_err(path))?;
    let mut w = BufWriter::new(file);
    serde_json::to_writer_pretty(&mut w, value).map_err(|error| ExportError::Json {
        path: path.to_path_buf(),
        error,
    })?;
    w.write_all(b"\n").map_err(io_err(path))?;
    let file = w.into_inner().map_err(|e| io_err(path)(e.into_error()))?;
    file.sync_all().map_err(io_err(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_bounds_round_half_up_and_small_groups_are_train_first() {
        assert_eq!(split_bounds(0), (0, 0));
        assert_eq!(split_bounds(1), (1, 1));
        assert_eq!(split_bounds(2), (1, 2));
        assert_eq!(split_bounds(3), (2, 3));
        assert_eq!(split_bounds(5), (4, 5));
        assert_eq!(split_bounds(10), (7, 9));
        assert_eq!(split_bounds(15), (11, 14)); // 10.5 → 11, 13.5 → 14
        assert_eq!(split_bounds(100), (70, 90));
        for n in 1..500 {
            let (b1, b2) = split_bounds(n);
            assert!(1 <= b1 && b1 <= b2 && b2 <= n, "{n}");
            // Within half a frame of 0.7 n and 0.9 n (exact: 10·b ∈ [7n − 5, 7n + 5)).
            assert!(10 * b1 + 5 > 7 * n && 10 * b1 <= 7 * n + 5, "{n}");
            assert!(10 * b2 + 5 > 9 * n && 10 * b2 <= 9 * n + 5, "{n}");
        }
        assert_eq!(split_of(0, 1), Split::Train);
        assert_eq!(split_of(1, 2), Split::Test);
        assert_eq!(split_of(9, 10), Split::Val);
    }

    #[test]
    fn partial_dir_is_a_sibling_of_out() {
        let (parent, partial) = partial_path(Path::new("a/b/ds/")).unwrap();
        assert_eq!(parent, Path::new("a/b"));
        let pid = std::process::id();
        assert_eq!(partial, Path::new(&format!("a/b/ds.partial-{pid}")));
        let (parent, _) = partial_path(Path::new("ds")).unwrap();
        assert_eq!(parent, Path::new("."));
        assert!(matches!(
            partial_path(Path::new("..")),
            Err(ExportError::BadOut(_))
        ));
    }
}
