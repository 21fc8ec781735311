//! Collapse histories (to be written).
