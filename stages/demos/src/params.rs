//! `[stages.demos]`: the demos stage's parameters (re-exported by [`crate::stage`], the stage's
//! contract). Their own module because every layer of the crate reads them and the stage sits on top.

use crate::mapping::DemoMapping;
use crate::sync::SyncParams;
use crate::validate::ValidationParams;

/// The `demos` stage parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct DemoParams {
    /// `surgforge` (default topics of the scripted expert), `dvrk` or `jigsaws`.
    #[schemars(extend("enum" = ["surgforge", "default", "dvrk", "jigsaws"]))]
    pub preset: String,
    /// A full mapping; replaces the preset when given.
    pub mapping: Option<DemoMapping>,
    pub sync: SyncParams,
    pub validation: ValidationParams,
    /// Episodes (pieces after a split) with fewer frames are left out.
    pub min_frames: usize,
    /// A LeRobot v3.0 dataset folder given as a recording: which of its features are the tools'
    /// state, colour and depth (`[stages.demos.lerobot]`).
    #[serde(skip_serializing_if = "crate::lerobot::LeRobotSource::is_default")]
    pub lerobot: crate::lerobot::LeRobotSource,
}

impl Default for DemoParams {
    fn default() -> Self {
        Self {
            preset: "surgforge".into(),
            mapping: None,
            sync: SyncParams::default(),
            validation: ValidationParams::default(),
            min_frames: 1,
            lerobot: Default::default(),
        }
    }
}

impl DemoParams {
    /// The mapping in force: `mapping` if given, else the preset.
    pub fn resolved_mapping(&self) -> std::result::Result<DemoMapping, String> {
        let m = match &self.mapping {
            Some(m) => m.clone(),
            None => DemoMapping::preset(&self.preset)
                .ok_or_else(|| format!("unknown preset {:?} (surgforge, dvrk, jigsaws)", self.preset))?,
        };
        m.check()?;
        Ok(m)
    }
}
