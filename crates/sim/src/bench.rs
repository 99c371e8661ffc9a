//! Rendering benchmark (being built).
