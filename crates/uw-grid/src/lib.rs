//! Decision, part one: the semantic grid (passable, class, priority, biological weight,
//! localisation error) at 10 cm.
//!
//! Status: not implemented yet. This crate will implement [`uw_core::GridMapper`]. It must never
//! depend on `ort` or `opencv` (checked by `cargo xtask test`).
