//! schemas/manifest.schema.json lists exactly the parameters each stage's struct accepts.

use std::collections::BTreeSet;

fn schema() -> serde_json::Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../schemas/manifest.schema.json");
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

fn schema_keys(stage: &str) -> BTreeSet<String> {
    schema()["$defs"]["stages"]["properties"][stage]["properties"].as_object().unwrap().keys().cloned().collect()
}

fn struct_keys<T: serde::Serialize>(value: T) -> BTreeSet<String> {
    serde_json::to_value(value).unwrap().as_object().unwrap().keys().cloned().collect()
}

#[test]
fn ct_parameters_match() {
    let params = surgforge_ct::stage::CtParams { spacing: Some([1.0; 3]), hu_clip: Some([0, 1]), ..Default::default() };
    assert_eq!(schema_keys("ct"), struct_keys(params));
}

#[test]
fn mesh_parameters_match() {
    let params = surgforge_mesh::MeshParams { decimate_max_error_mm: Some(1.0), ..Default::default() };
    assert_eq!(schema_keys("mesh"), struct_keys(params));
}

#[test]
fn scene_parameters_match() {
    assert_eq!(schema_keys("scene"), struct_keys(surgforge_scene::SceneParams::default()));
}

#[test]
fn demos_parameters_match() {
    assert_eq!(schema_keys("demos"), struct_keys(surgforge_demos::DemoParams::default()));
}

#[test]
fn expert_and_shard_parameters_match() {
    assert_eq!(schema_keys("expert"), struct_keys(surgforge_expert::ExpertParams::default()));
    assert_eq!(schema_keys("shard"), struct_keys(surgforge_shard::ShardParams::default()));
}

#[test]
fn every_stage_has_a_schema_entry() {
    let listed: BTreeSet<String> =
        schema()["$defs"]["stages"]["properties"].as_object().unwrap().keys().cloned().collect();
    let mut stages: BTreeSet<String> = pipeline::stages::all().iter().map(|s| s.name().to_string()).collect();
    stages.insert(surgforge_shard::STAGE.to_string());
    assert_eq!(listed, stages);
}

#[test]
fn segment_parameters_match() {
    let params = surgforge_segment::SegmentParams { model: Some("m".into()), ..Default::default() };
    assert_eq!(schema_keys("segment"), struct_keys(params));
    let post = schema()["$defs"]["stages"]["properties"]["segment"]["properties"]["postprocess"]["properties"]
        .as_object()
        .unwrap()
        .keys()
        .cloned()
        .collect::<BTreeSet<String>>();
    assert_eq!(post, struct_keys(surgforge_segment::PostProcess::default()));
}
