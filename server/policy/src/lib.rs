//! Concept policy models.
