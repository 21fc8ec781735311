//! Budgets: the memory budget that schedules parallel per-mesh work (ARCHITECTURE.md, "Memory"); the
//! vertex budgets of ALGORITHM.md section 6 join it with the reduction.

pub mod memory;

pub use memory::{MemoryBudget, MemoryGrant};
