//! Small synthetic episodes for tests, examples and benchmarks: deterministic gradients with a
//! moving square in colour, a tilted plane in depth, smooth tool trajectories.

use std::sync::Arc;

use surgforge_contract::CameraIntrinsics;
use surgforge_demos::episode::actions_from_states;
use surgforge_demos::pixels::{DepthImage, RgbImage};
use surgforge_demos::{Episode, Frame, SyncReport};

use crate::input::{EpisodeInput, SceneGeometry, SceneMesh};
use surgforge_contract::Pose;

/// An episode of `frames` frames of `size`×`size` pixels; `variant` changes every value.
pub fn synthetic_episode(id: &str, frames: usize, size: u32, variant: u32) -> Episode {
    let frames_v: Vec<Frame> = (0..frames)
        .map(|i| {
            let (w, h) = (size, size);
            let mut data = Vec::with_capacity((w * h * 3) as usize);
            let sq = (i as u32 * 2 + variant) % size.max(1);
            for y in 0..h {
                for x in 0..w {
                    let inside = x >= sq && x < sq + size / 4 && y >= size / 3 && y < size / 3 + size / 4;
                    let v = (x * 7 + y * 3 + variant * 11 + i as u32) as u8;
                    data.extend_from_slice(&if inside {
                        [230, 230, 235]
                    } else {
                        [150u8.wrapping_add(v / 4), 60 + v / 8, 50]
                    });
                }
            }
            let depth: Vec<u16> = (0..h).flat_map(|y| (0..w).map(move |x| (90 + y * 3 + x + variant) as u16)).collect();
            Frame {
                timestamp_ns: 1_000_000_000 + i as i64 * 33_333_333,
                color: RgbImage { width: w, height: h, data },
                depth: Some(DepthImage { width: w, height: h, data: depth }),
            }
        })
        .collect();
    let states: Vec<surgforge_contract::ToolState> = (0..frames)
        .map(|i| {
            let t = i as f32 / 30.0 + variant as f32;
            let (s, c) = ((0.5 * t).sin(), (0.5 * t).cos());
            [
                10.0 * s,
                5.0 * c,
                40.0 + t,
                0.0,
                0.0,
                (0.25 * t).sin(),
                (0.25 * t).cos(),
                -10.0 * c,
                4.0 * s,
                42.0 - t,
                0.0,
                (0.2 * t).sin(),
                0.0,
                (0.2 * t).cos(),
                if i % 10 < 5 { 1.0 } else { 0.0 },
                0.3 + 0.2 * s,
            ]
        })
        .map(surgforge_contract::ToolState)
        .collect();
    let k = [size as f64, 0.0, size as f64 / 2.0, 0.0, size as f64, size as f64 / 2.0, 0.0, 0.0, 1.0];
    Episode {
        id: id.into(),
        actions: actions_from_states(&states),
        states,
        frames: frames_v,
        camera_info: Some(CameraIntrinsics {
            width: size,
            height: size,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k,
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [k[0], 0.0, k[2], 0.0, 0.0, k[4], k[5], 0.0, 0.0, 0.0, 1.0, 0.0],
            ..Default::default()
        }),
        report: SyncReport::default(),
        camera_poses: None,
        buttons: Vec::new(),
        frame_clock: None,
    }
}

/// A scene with a kidney (tetrahedron) and a tumour, and a camera 100 mm above the origin.
pub fn synthetic_scene() -> SceneGeometry {
    let tet = |s: f32, c: [f32; 3]| -> Vec<[f32; 3]> {
        vec![[c[0] + s, c[1], c[2]], [c[0], c[1] + s, c[2]], [c[0], c[1], c[2] + s], [c[0], c[1], c[2]]]
    };
    let tris = vec![[0, 1, 2], [0, 3, 1], [1, 3, 2], [2, 3, 0]];
    SceneGeometry {
        meshes: vec![
            SceneMesh {
                name: "kidney".into(),
                positions_mm: tet(50.0, [0.0; 3]),
                triangles: tris.clone(),
                rgba: [0.7, 0.3, 0.3, 1.0],
            },
            SceneMesh {
                name: "tumor".into(),
                positions_mm: tet(12.0, [20.0, 5.0, 5.0]),
                triangles: tris,
                rgba: [0.9, 0.8, 0.3, 1.0],
            },
        ],
        camera_pose: Some(Pose { translation: [0.0, 0.0, 100.0], rotation: [1.0, 0.0, 0.0, 0.0] }),
    }
}

/// `patients` patients (`case_00000`, …) with `episodes` episodes of `frames` frames each.
pub fn synthetic_inputs(patients: usize, episodes: usize, frames: usize, size: u32) -> Vec<EpisodeInput> {
    let scene = Arc::new(synthetic_scene());
    let mut out = vec![];
    for p in 0..patients {
        let pid = format!("case_{p:05}");
        for e in 0..episodes {
            let ep = synthetic_episode(&format!("demo_{e:03}"), frames, size, (p * 31 + e) as u32);
            // Encoding our own well-formed images cannot fail.
            let mut input = EpisodeInput::from_episode(&pid, &pid, &ep).expect("synthetic episode encodes");
            input.scene = Some(scene.clone());
            out.push(input);
        }
    }
    out
}
