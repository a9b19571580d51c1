//! croissant.json: the Croissant 1.1 JSON-LD metadata of a release (with the RAI fields that
//! apply), a pure function of its dataset.json. [`crate::release`] writes it and
//! [`crate::verify`] checks it.

use serde_json::{Value, json};

use crate::manifest::DatasetManifest;

/// Methods the dataset's stages follow, cited in the card and croissant.json.
pub const CITATIONS: &[&str] = &[
    "Heller N. et al. The KiTS21 Challenge: Automatic segmentation of kidneys, renal tumors, and renal cysts in corticomedullary-phase CT. arXiv:2307.01984 (2023). (KiTS23 label convention)",
    "Ronneberger O., Fischer P., Brox T. U-Net: Convolutional Networks for Biomedical Image Segmentation. MICCAI 2015.",
    "Lorensen W. E., Cline H. E. Marching cubes: A high resolution 3D surface construction algorithm. SIGGRAPH 1987.",
    "Taubin G. A signal processing approach to fair surface design. SIGGRAPH 1995.",
    "Garland M., Heckbert P. S. Surface simplification using quadric error metrics. SIGGRAPH 1997.",
    "Akhtar M. et al. Croissant: A Metadata Format for ML-Ready Datasets. NeurIPS 2024 Datasets and Benchmarks.",
];

fn spdx_url(id: &str) -> String {
    if id.is_empty() { "https://spdx.org/licenses/".into() } else { format!("https://spdx.org/licenses/{id}.html") }
}

/// The Croissant 1.1 JSON-LD @context (as mlcroissant 1.1 writes it).
fn croissant_context() -> Value {
    json!({
        "@language": "en", "@vocab": "https://schema.org/", "arrayShape": "cr:arrayShape", "citeAs": "cr:citeAs",
        "column": "cr:column", "conformsTo": "dct:conformsTo", "containedIn": "cr:containedIn",
        "cr": "http://mlcommons.org/croissant/", "rai": "http://mlcommons.org/croissant/RAI/",
        "data": {"@id": "cr:data", "@type": "@json"}, "dataType": {"@id": "cr:dataType", "@type": "@vocab"},
        "dct": "http://purl.org/dc/terms/", "description": {"@container": "@language"},
        "equivalentProperty": "cr:equivalentProperty", "examples": {"@id": "cr:examples", "@type": "@json"},
        "extract": "cr:extract", "field": "cr:field", "fileProperty": "cr:fileProperty",
        "fileObject": "cr:fileObject", "fileSet": "cr:fileSet", "format": "cr:format", "includes": "cr:includes",
        "isArray": "cr:isArray", "isLiveDataset": "cr:isLiveDataset", "jsonPath": "cr:jsonPath", "key": "cr:key",
        "md5": "cr:md5", "name": {"@container": "@language"}, "parentField": "cr:parentField", "path": "cr:path",
        "recordSet": "cr:recordSet", "references": "cr:references", "regex": "cr:regex", "repeated": "cr:repeated",
        "replace": "cr:replace", "samplingRate": "cr:samplingRate", "sc": "https://schema.org/",
        "separator": "cr:separator", "source": "cr:source", "subField": "cr:subField", "transform": "cr:transform"
    })
}

/// croissant.json of a release whose dataset.json is `m` (its own sha256 `dj_sha`).
pub fn croissant(m: &DatasetManifest, dj_sha: &str) -> Value {
    let mut dist = vec![json!({
        "@type": "cr:FileObject", "@id": "dataset.json", "name": "dataset.json",
        "description": "Dataset manifest: provenance, features, splits, stats, files, episode index.",
        "contentUrl": "dataset.json", "encodingFormat": "application/json", "sha256": dj_sha,
    })];
    for f in m.files.iter().filter(|f| f.kind == "parquet") {
        dist.push(json!({
            "@type": "cr:FileObject", "@id": f.path, "name": f.path, "contentUrl": f.path,
            "contentSize": format!("{} B", f.size), "encodingFormat": "application/x-parquet", "sha256": f.sha256,
        }));
    }
    dist.push(json!({
        "@type": "cr:FileSet", "@id": "parquet-shards", "name": "parquet-shards",
        "description": "One shard per patient: every synchronised frame of its episodes.",
        "encodingFormat": "application/x-parquet", "includes": "data/*/*.parquet",
    }));
    if m.files.iter().any(|f| f.kind == "mcap") {
        dist.push(json!({
            "@type": "cr:FileSet", "@id": "mcap-episodes", "name": "mcap-episodes",
            "description": "One MCAP per episode (Foxglove protobuf schemas) for Foxglove and Rerun.",
            "encodingFormat": "application/octet-stream", "includes": "mcap/*/*.mcap",
        }));
    }
    let fields: Vec<Value> = m
        .features
        .iter()
        .map(|f| {
            let dt = match f.dtype.as_str() {
                "int64" => "sc:Integer",
                "float32" | "float64" => "sc:Float",
                "image" => "sc:ImageObject",
                _ => "sc:Text",
            };
            let mut v = json!({
                "@type": "cr:Field", "@id": format!("frames/{}", f.name), "name": f.name,
                "description": match &f.unit { Some(u) => format!("{} [{u}]", f.description), None => f.description.clone() },
                "dataType": dt,
                "source": {"fileSet": {"@id": "parquet-shards"}, "extract": {"column": f.name}},
            });
            if f.dtype != "image" && f.shape != [1] {
                v["isArray"] = json!(true);
                v["arrayShape"] = json!(f.shape.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(","));
            }
            v
        })
        .collect();
    let mut c = json!({
        "@context": croissant_context(),
        "@type": "sc:Dataset",
        "conformsTo": "http://mlcommons.org/croissant/1.1",
        "name": m.name,
        "description": if m.description.is_empty() { format!("{} {}: surgical-robot imitation-learning frames", m.name, m.version) } else { m.description.clone() },
        "version": m.version,
        "license": spdx_url(&m.license),
        "citeAs": CITATIONS.join("\n"),
        "keywords": ["surgical robotics", "imitation learning", "RGB-D", "CT", "kidney"],
        "creator": m.creators.iter().map(|c| json!({"@type": "sc:Person", "name": c})).collect::<Vec<_>>(),
        "isLiveDataset": false,
        "distribution": dist,
        "recordSet": [{
            "@type": "cr:RecordSet", "@id": "frames", "name": "frames",
            "description": "One record per synchronised camera frame.",
            "key": {"@id": "frames/index"},
            "field": fields,
        }],
        "rai:dataCollection": "Per patient: CT volume (NIfTI/DICOM) → organ segmentation → meshes → simulation scene → demonstrations (recorded ROS bags or a scripted expert) synchronised onto the camera clock; frames sharded by patient.",
        "rai:dataCollectionType": ["Simulation", "Secondary data analysis (public CT scans)"],
        "rai:dataPreprocessingProtocol": format!("Tool states interpolated onto camera timestamps; actions are the next frame's state; images stored as PNG without re-encoding. Stage parameters: {}", serde_json::to_string(&m.provenance.stage_parameters).unwrap_or_default()),
        "rai:dataUseCases": "Training and evaluating imitation-learning policies for robotic kidney surgery in simulation. Not for clinical decisions.",
        "rai:dataLimitations": "Simulated scenes built from CT anatomy; tissue behaviour, lighting and tool dynamics are those of the simulator. Few patients make the test split small.",
        "rai:dataBiases": "Anatomy reflects the source CT cohort (e.g. KiTS23 patients); scripted demonstrations reflect one expert strategy.",
        "rai:personalSensitiveInformation": "Derived from de-identified CT scans; no images of people, names or dates are included. Patient ids are the source dataset's case ids.",
        "rai:hasSyntheticData": true,
        "rai:dataReleaseMaintenancePlan": "Versions are immutable; a change is a new semver version with a new release directory and `pipeline diff` between them.",
    });
    if let Some(u) = &m.url {
        c["url"] = json!(u);
    }
    c
}
