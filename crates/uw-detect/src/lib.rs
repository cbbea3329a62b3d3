//! Perception: finds plastic, biological matter and ROVs in underwater images.
//!
//! Status: not implemented yet. This crate will hold `YoloDetector` (an `ort`-backed
//! implementation of [`uw_core::Detector`]), the underwater enhancement (CLAHE, colour
//! compensation), the paper's augmentations, the Trash-ICRA19 reader and the mAP evaluation.
//! It exports nothing until those work, so nobody can call a placeholder.
