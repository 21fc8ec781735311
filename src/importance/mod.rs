//! Importance gathering (to be written).
