//! `scene`: meshes → a simulator environment with the tumour-bearing kidney at the origin, the tumour's
//! pose and cutting path, camera and tool start poses, materials, scene.json and a SOFA scene.
//!
//! Not built yet (issue 6).
