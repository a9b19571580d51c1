//! Planning: for one patient, each stage's resolved parameters, input hashes and key.

use crate::manifest::{Manifest, Patient};
use crate::stages::PatientStage;
use crate::store::{FingerprintCache, stage_key};
use std::collections::BTreeMap;

/// A stage as it would run for one patient.
#[derive(Clone)]
pub struct Planned {
    pub stage: &'static dyn PatientStage,
    pub params: serde_json::Value,
    /// Input name → content hash (files) or `stage:<name>` → the upstream key.
    pub inputs: BTreeMap<String, String>,
    pub key: String,
}

/// Plans `stages` (in run order) for `patient`. An error names the stage and the file or key.
pub fn plan_patient(
    manifest: &Manifest,
    patient: &Patient,
    stages: &[&'static dyn PatientStage],
    cache: &mut FingerprintCache,
) -> Result<Vec<Planned>, (String, String)> {
    let mut planned: Vec<Planned> = Vec::with_capacity(stages.len());
    for &stage in stages {
        let params = stage
            .params(manifest, patient)
            .map_err(|e| (stage.name().to_string(), format!("parameters [stages.{}]: {e}", stage.name())))?;
        let mut inputs = BTreeMap::new();
        for (name, path) in stage.input_files(manifest, patient, &params) {
            let hash = cache.hash(&path).map_err(|e| {
                (stage.name().to_string(), format!("{}: input `{name}` cannot be read: {e}", path.display()))
            })?;
            inputs.insert(name, hash);
        }
        for dep in stage.deps() {
            let up = planned
                .iter()
                .find(|p| p.stage.name() == *dep)
                .ok_or_else(|| (stage.name().to_string(), format!("depends on stage `{dep}`, which is not planned")))?;
            inputs.insert(format!("stage:{dep}"), up.key.clone());
        }
        let key = stage_key(stage.name(), stage.version(), &stage.key_params(&params), &inputs);
        planned.push(Planned { stage, params, inputs, key });
    }
    Ok(planned)
}
