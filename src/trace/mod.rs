//! Path tracer on the in-memory proxy scene (to be written).
