//! Quadric decimation with a pluggable priority (to be written).
