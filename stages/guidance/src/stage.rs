//! `[stages.guidance]`: a camera-guidance model fitted over a dataset version, as that version's
//! artefact (`<out>/guidance/<version>/`). The episodes of the fit split (train) that record the
//! camera pose give the 9-D tuples; N is chosen by BIC over a range (the study: 1–30) on a seeded
//! subsample and refitted on all of them; the model is evaluated on the other splits' episodes.
//!
//! Files written (all deterministic: the same dataset and parameters give the same bytes):
//!
//! | file | what |
//! |---|---|
//! | `model.json` | the mixture (`surgforge-guidance-gmm` v1, [`crate::model`]) over `inputs` then `outputs` |
//! | `bic.json`, `bic.svg` | the BIC/AIC curve of the sweep (only when `min_components < max_components`) |
//! | `eval.json` | camera error and camera-to-tools distance on each evaluated split, and per episode |

use std::path::Path;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::json;
use surgforge_contract::{ArtefactStage, FileError, Metrics};

use crate::dataset::{DatasetEpisode, read_dataset_tuples};
use crate::eval::{Measures, mixture_mean};
use crate::{FitParams, ModelFile, Regression, SelectParams, TUPLE_NAMES};

pub const NAME: &str = "guidance";
/// 1: the first version.
pub const VERSION: u32 = 1;

/// `[stages.guidance]`: present in the manifest = fit a model over the dataset version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct GuidanceParams {
    /// Dimensions conditioned on, by name: `left_x left_y left_z right_x right_y right_z camera_x
    /// camera_y camera_z` (left = the cauter, right = the grasper).
    pub inputs: Vec<String>,
    /// Dimensions predicted (three, the camera position, for the evaluation).
    pub outputs: Vec<String>,
    /// Fewest components the BIC sweep tries.
    #[schemars(range(min = 1))]
    pub min_components: usize,
    /// Most components the BIC sweep tries; equal to `min_components`: that N, no sweep.
    #[schemars(range(min = 1))]
    pub max_components: usize,
    /// Samples each fit of the sweep uses (seeded, without replacement); 0: all. The chosen N is
    /// refitted on all samples.
    pub subsample: usize,
    /// Stop when the mean log-likelihood per sample changes by less than this (nats).
    pub tol: f64,
    /// Added to every covariance's diagonal (mm²).
    pub reg_covar: f64,
    /// Iteration cap of each restart.
    #[schemars(range(min = 1))]
    pub max_iter: usize,
    /// Restarts from different seeds; the best final log-likelihood is kept.
    #[schemars(range(min = 1))]
    pub n_init: usize,
    /// Lloyd iterations after k-means++ seeding.
    pub kmeans_iterations: usize,
    pub seed: u64,
    /// The split whose episodes the model is fitted on; the other splits' are evaluated.
    #[schemars(extend("enum" = ["train", "validation", "test"]))]
    pub fit_split: String,
}

impl Default for GuidanceParams {
    fn default() -> Self {
        let f = FitParams::default();
        GuidanceParams {
            inputs: TUPLE_NAMES[..6].iter().map(|s| s.to_string()).collect(),
            outputs: TUPLE_NAMES[6..].iter().map(|s| s.to_string()).collect(),
            min_components: 1,
            max_components: 30,
            subsample: SelectParams::default().subsample.unwrap_or(0),
            tol: f.tol,
            reg_covar: f.reg_covar,
            max_iter: f.max_iter,
            n_init: f.n_init,
            kmeans_iterations: f.kmeans_iterations,
            seed: f.seed,
            fit_split: "train".into(),
        }
    }
}

impl GuidanceParams {
    fn fit_params(&self, n_components: usize) -> FitParams {
        FitParams {
            n_components,
            tol: self.tol,
            reg_covar: self.reg_covar,
            max_iter: self.max_iter,
            n_init: self.n_init,
            kmeans_iterations: self.kmeans_iterations,
            seed: self.seed,
        }
    }

    /// Tuple columns of inputs and outputs; an error names a bad one.
    fn columns(&self) -> Result<(Vec<usize>, Vec<usize>), String> {
        let idx = |names: &[String], key: &str| -> Result<Vec<usize>, String> {
            names
                .iter()
                .map(|n| {
                    TUPLE_NAMES.iter().position(|t| t == n).ok_or_else(|| {
                        format!("[stages.guidance] {key}: no dimension {n:?} (have {})", TUPLE_NAMES.join(", "))
                    })
                })
                .collect()
        };
        let (i, o) = (idx(&self.inputs, "inputs")?, idx(&self.outputs, "outputs")?);
        if i.is_empty() || o.len() != 3 {
            return Err("[stages.guidance]: inputs need one dimension or more, outputs the camera's three".into());
        }
        if i.iter().chain(&o).enumerate().any(|(k, a)| i.iter().chain(&o).take(k).any(|b| b == a)) {
            return Err("[stages.guidance]: a dimension is listed twice in inputs and outputs".into());
        }
        Ok((i, o))
    }

    fn check(&self) -> Result<(), String> {
        self.columns()?;
        if self.min_components == 0 || self.max_components < self.min_components {
            return Err(format!(
                "[stages.guidance]: components {}..={} is empty or starts at 0",
                self.min_components, self.max_components
            ));
        }
        if !["train", "validation", "test"].contains(&self.fit_split.as_str()) {
            return Err(format!("[stages.guidance] fit_split: {:?} is not train, validation or test", self.fit_split));
        }
        Ok(())
    }
}

pub struct GuidanceStage;

impl ArtefactStage for GuidanceStage {
    const NAME: &'static str = NAME;
    const VERSION: u32 = VERSION;
    type Params = GuidanceParams;
    type Error = FileError;

    fn params(table: toml::Table) -> Result<GuidanceParams, String> {
        let p: GuidanceParams = table.try_into().map_err(|e: toml::de::Error| e.to_string().trim().to_string())?;
        p.check()?;
        Ok(p)
    }

    fn run(dataset_dir: &Path, params: &GuidanceParams, out_dir: &Path) -> Result<Metrics, FileError> {
        run(dataset_dir, params, out_dir)
    }
}

fn run(dataset_dir: &Path, params: &GuidanceParams, out_dir: &Path) -> Result<Metrics, FileError> {
    let dj = dataset_dir.join("dataset.json");
    let err = |p: &Path, e: String| FileError::new(p, e);
    params.check().map_err(|e| err(&dj, e))?;
    let (inputs, outputs) = params.columns().map_err(|e| err(&dj, e))?;
    let (episodes, total) = read_dataset_tuples(dataset_dir).map_err(|e| err(&dj, e))?;
    let fit_eps: Vec<&DatasetEpisode> = episodes.iter().filter(|e| e.split == params.fit_split).collect();
    if fit_eps.is_empty() {
        return Err(err(
            &dj,
            format!(
                "no episode of split {} records a camera pose ({} of the version's {total} episodes do): map a \
                 camera_pose topic in [stages.demos.mapping]",
                params.fit_split,
                episodes.len()
            ),
        ));
    }
    let dims: Vec<usize> = inputs.iter().chain(&outputs).copied().collect();
    let samples: Vec<f64> = fit_eps
        .iter()
        .flat_map(|e| e.tuples.chunks_exact(9).flat_map(|row| dims.iter().map(move |&c| row[c])))
        .collect();
    let n = samples.len() / dims.len();

    let mut sweep = json!(null);
    let k = if params.min_components == params.max_components {
        params.min_components
    } else {
        let sp = SelectParams {
            min_components: params.min_components,
            max_components: params.max_components,
            subsample: (params.subsample > 0).then_some(params.subsample),
            fit: params.fit_params(params.min_components),
        };
        let sel = crate::select(&samples, dims.len(), &sp).map_err(|e| err(&dj, format!("BIC sweep: {e}")))?;
        let mut text = serde_json::to_vec_pretty(&sel).map_err(|e| err(out_dir, e.to_string()))?;
        text.push(b'\n');
        write(&out_dir.join("bic.json"), &text)?;
        write(&out_dir.join("bic.svg"), crate::select::curve_svg(&sel).as_bytes())?;
        sweep = json!({ "chosen": sel.chosen, "best_aic": sel.best_aic, "n_samples": sel.n_samples });
        sel.chosen
    };
    let fp = params.fit_params(k);
    let fitted = crate::fit(&samples, dims.len(), &fp).map_err(|e| err(&dj, format!("fit of N = {k}: {e}")))?;
    let names: Vec<&str> = dims.iter().map(|&i| TUPLE_NAMES[i]).collect();
    let model = ModelFile::from_fit(&fitted, &fp, &names, "mm");
    let model_path = out_dir.join("model.json");
    crate::write_model(&model_path, &model).map_err(|e| err(&model_path, e.to_string()))?;

    // Evaluation on the other splits: the model's dimensions are inputs then outputs.
    let gmm = model.gmm().map_err(|e| err(&model_path, e))?;
    let ni = inputs.len();
    let reg = Regression::new(&gmm, &(0..ni).collect::<Vec<_>>(), &(ni..ni + 3).collect::<Vec<_>>())
        .map_err(|e| err(&model_path, e.to_string()))?;
    let base = mixture_mean(&model, reg.outputs());
    let mut splits = serde_json::Map::new();
    let mut per_episode = Vec::new();
    for split in ["train", "validation", "test"] {
        let mut all = Measures::default();
        for e in episodes.iter().filter(|e| e.split == split) {
            let ms = Measures::of_tuples(&reg, &inputs, &base, &e.tuples)
                .map_err(|x| err(&dj, format!("{}: {x}", e.key)))?;
            let mut row = ms.report();
            row["episode"] = json!(e.key);
            row["split"] = json!(split);
            per_episode.push(row);
            all.extend(&ms);
        }
        if !all.error.is_empty() {
            let mut r = all.report();
            r["episodes"] = json!(episodes.iter().filter(|e| e.split == split).count());
            splits.insert(split.to_string(), r);
        }
    }
    let eval = json!({ "fit_split": params.fit_split, "splits": splits, "episodes": per_episode });
    let mut text = serde_json::to_vec_pretty(&eval).map_err(|e| err(out_dir, e.to_string()))?;
    text.push(b'\n');
    write(&out_dir.join("eval.json"), &text)?;

    let s = &fitted.stats;
    let held_out = ["test", "validation"].iter().find_map(|k| splits.get(*k).map(|r| (k, r.clone())));
    Ok(json!({
        "episodes_with_camera_pose": episodes.len(),
        "episodes": total,
        "fit_episodes": fit_eps.len(),
        "n_samples": n,
        "n_components": k,
        "sweep": sweep,
        "log_likelihood": s.log_likelihood,
        "iterations": s.iterations,
        "converged": s.converged,
        "bic": s.bic,
        "held_out": held_out.map(|(k, r)| json!({
            "split": k,
            "camera_error_mm_mean": r["camera_error_mm"]["mean"],
            "camera_error_mm_median": r["camera_error_mm"]["median"],
            "camera_error_mm_p95": r["camera_error_mm"]["p95"],
            "baseline_error_mm": r["baseline_error_mm"],
        })),
    }))
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), FileError> {
    std::fs::write(path, bytes).map_err(|e| FileError::new(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn params_default_to_the_study_and_refuse_bad_tables() {
        let p = GuidanceStage::params(toml::Table::new()).unwrap();
        assert_eq!((p.min_components, p.max_components), (1, 30));
        assert_eq!(p.inputs.len(), 6);
        assert_eq!(p.outputs, ["camera_x", "camera_y", "camera_z"]);
        let t = |s: &str| GuidanceStage::params(s.parse::<toml::Table>().unwrap());
        assert!(t("min_components = 5\nmax_components = 2").unwrap_err().contains("empty"));
        assert!(t("inputs = [\"left_q\"]").unwrap_err().contains("left_q"));
        assert!(t("outputs = [\"camera_x\"]").unwrap_err().contains("three"));
        assert!(t("inputs = [\"left_x\", \"left_x\"]").unwrap_err().contains("twice"));
        assert!(t("fit_split = \"dev\"").unwrap_err().contains("dev"));
        assert!(t("componentss = 3").is_err());
    }
}
