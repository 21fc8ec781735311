//! Pipeline stages over the store, each reading one generation and writing the next, mesh by mesh.
//! (The resumable `run` job that chains them comes with the reduction.)

pub mod predecimate;
