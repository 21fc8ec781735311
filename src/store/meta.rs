//! The one place that talks to bincode (pinned at 2.0.1: it is no longer maintained, so it stays behind
//! this module). Only small metadata goes through here; bulk data is raw POD in chunks.
//!
//! Configuration (normative, `format/container.md`): `bincode::config::standard()` with little-endian,
//! fixed-width integers, and a 256 MiB limit, through bincode's serde support.

use serde::de::DeserializeOwned;
use serde::Serialize;
use std::path::Path;

use crate::error::{Error, Result};

/// Largest metadata block a reader accepts.
pub const META_LIMIT: usize = 256 << 20;

fn config() -> impl bincode::config::Config {
    bincode::config::standard()
        .with_little_endian()
        .with_fixed_int_encoding()
        .with_limit::<META_LIMIT>()
}

/// Encode metadata.
pub fn encode<T: Serialize>(value: &T) -> Vec<u8> {
    // Encoding plain serde structs into a Vec cannot fail short of the size limit, which our metadata
    // never approaches; an error here is a bug, so it is reported rather than hidden.
    bincode::serde::encode_to_vec(value, config()).unwrap_or_else(|e| panic!("metadata does not encode: {e}"))
}

/// Decode metadata read from `path`; the whole block must be consumed.
pub fn decode<T: DeserializeOwned>(path: &Path, bytes: &[u8]) -> Result<T> {
    let (v, n): (T, usize) = bincode::serde::decode_from_slice(bytes, config())
        .map_err(|e| Error::corrupt(path, format!("metadata does not decode: {e}")))?;
    if n != bytes.len() {
        return Err(Error::corrupt(
            path,
            format!("metadata has {} trailing bytes", bytes.len() - n),
        ));
    }
    Ok(v)
}
