//! One mesh in memory as flat arrays (to be written).
