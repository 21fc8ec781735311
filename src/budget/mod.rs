//! Budgets: the memory budget that schedules parallel per-mesh work (ARCHITECTURE.md, "Memory"); the
//! vertex budgets of ALGORITHM.md section 6 that split the scene's vertex target across meshes.

pub mod memory;
pub mod vertex;

pub use memory::{estimate, MemoryBudget, MemoryGrant};
pub use vertex::{
    demand_weights, paper_exponent, split, BudgetOptions, BudgetRule, Budgets, MeshDemand, CULL_BELOW,
    DEFAULT_BUDGET_EXPONENT, PAPER_BUDGET_EXPONENT,
};
