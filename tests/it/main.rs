//! The one integration-test binary: store behaviour, the CLI, and round trips through every format.

mod cells;
mod cli;
mod fidelity;
mod fuzz_corpus;
mod job;
mod predecimate;
mod production;
mod roundtrip;
mod safety_cli;
mod safety_ingest;
mod safety_store;
mod safety_trace;
mod slurm;
mod store;
mod tasks;
