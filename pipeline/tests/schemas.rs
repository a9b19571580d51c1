//! schemas/*.schema.json are generated from the serde structs (schemars): this renders each one and
//! fails when the committed file differs. `UPDATE_SCHEMAS=1 cargo test --workspace --test schemas`
//! writes them instead.

use std::path::PathBuf;

/// Pretty JSON with a trailing newline, keys sorted (serde_json's map).
fn render(schema: &schemars::Schema) -> String {
    let mut text = serde_json::to_string_pretty(schema).unwrap();
    text.push('\n');
    text
}

fn check(file: &str, schema: schemars::Schema) {
    let path = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../schemas")).join(file);
    let text = render(&schema);
    if std::env::var_os("UPDATE_SCHEMAS").is_some_and(|v| v == "1") {
        std::fs::write(&path, &text).unwrap();
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    if committed != text {
        let line = committed
            .lines()
            .zip(text.lines())
            .position(|(a, b)| a != b)
            .unwrap_or_else(|| committed.lines().count().min(text.lines().count()))
            + 1;
        panic!(
            "{} differs from what the structs give (first at line {line}: {:?} vs {:?}); regenerate it with \
             `UPDATE_SCHEMAS=1 cargo test --workspace --test schemas`",
            path.display(),
            committed.lines().nth(line - 1).unwrap_or(""),
            text.lines().nth(line - 1).unwrap_or(""),
        );
    }
}

#[test]
fn manifest_schema_is_generated() {
    check("manifest.schema.json", pipeline::manifest::json_schema());
}

#[test]
fn scene_schema_is_generated() {
    check("scene.schema.json", surgforge_scene::scene_json::json_schema());
}

#[test]
fn dataset_schema_is_generated() {
    check("dataset.schema.json", surgforge_shard::manifest::json_schema());
}
