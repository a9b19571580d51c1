//! `segment`: kidney / tumour / cyst label maps from a canonical CT with a 3D U-Net in burn.
//!
//! Not built yet (issue 9). Until it is, patients must come with provided label maps (`labels` in the
//! manifest); the pipeline says so instead of pretending to segment.
