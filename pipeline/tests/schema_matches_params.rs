//! What the manifest schema cannot get from the structs it is generated from (tests/schemas.rs):
//! that `[stages]` lists exactly the stages the pipeline runs, and that its patterns for ids and the
//! version accept exactly what `Manifest::load` accepts.

use std::collections::BTreeSet;

use serde_json::Value;

fn schema() -> Value {
    serde_json::to_value(pipeline::manifest::json_schema()).unwrap()
}

#[test]
fn every_stage_has_a_schema_entry() {
    let listed: BTreeSet<String> =
        schema()["$defs"]["Stages"]["properties"].as_object().unwrap().keys().cloned().collect();
    let mut stages: BTreeSet<String> = pipeline::stages::all().iter().map(|s| s.name().to_string()).collect();
    stages.insert(surgforge_shard::NAME.to_string());
    stages.extend(pipeline::stages::artefacts().iter().map(|s| s.name().to_string()));
    assert_eq!(listed, stages);
}

/// Whether the manifest with this dataset name, version and patient id loads.
fn loads(name: &str, version: &str, id: &str) -> bool {
    let s = |v: &str| toml::Value::String(v.into()).to_string();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.toml");
    let text = format!(
        "[dataset]\nname = {}\nversion = {}\n[[patients]]\nid = {}\nct = \"x.nii\"\n",
        s(name),
        s(version),
        s(id)
    );
    std::fs::write(&path, text).unwrap();
    pipeline::manifest::Manifest::load(&path).is_ok()
}

fn pattern(schema: &Value, def: &str, key: &str) -> regex::Regex {
    let p = schema["$defs"][def]["properties"][key]["pattern"].as_str().unwrap_or_else(|| panic!("{def}.{key}"));
    regex::Regex::new(p).unwrap()
}

#[test]
fn id_and_version_patterns_agree_with_the_parser() {
    let schema = schema();
    let (name, id, version) = (
        pattern(&schema, "Dataset", "name"),
        pattern(&schema, "Patient", "id"),
        pattern(&schema, "Dataset", "version"),
    );
    let ids = ["a", "case_00001", "A-b.c_9", "-x", "_x", "x.", "..", ".hidden", "", "a b", "a/b", "é", "a*"];
    for v in ids {
        assert_eq!(name.is_match(v), loads(v, "0.1.0", "p"), "dataset.name = {v:?}");
        assert_eq!(id.is_match(v), loads("d", "0.1.0", v), "patients[0].id = {v:?}");
    }
    let versions = [
        "0.1.0",
        "10.20.30",
        "1.0.0-rc.1",
        "1.0.0-alpha.beta-2",
        "1.0.0-0a",
        "1.2.3+build.5",
        "1.2.3-rc.1+001",
        "1.0",
        "1",
        "v1.0.0",
        "01.0.0",
        "1.00.0",
        "1.0.0-01",
        "1.0.0-",
        "1.0.0+",
        "1.0.0-a..b",
        "1.0.0 ",
        "1.0.0-é",
    ];
    for v in versions {
        assert_eq!(version.is_match(v), loads("d", v, "p"), "dataset.version = {v:?}");
    }
}
