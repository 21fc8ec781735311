//! A counting semaphore over bytes: per-mesh tasks run in parallel only while the sum of their estimated
//! working sets fits the limit. A task that alone does not fit is an error naming it and what it needs.
//!
//! Waiting is safe inside rayon workers: a waiting task waits only for tasks that already hold memory and
//! are running, never for queued ones, so the pool cannot deadlock on the budget.

use std::sync::{Condvar, Mutex};

use crate::error::{Error, Result};

/// Bytes available to concurrent tasks.
pub struct MemoryBudget {
    limit: u64,
    used: Mutex<u64>,
    freed: Condvar,
}

/// Memory held by one task; given back when dropped.
pub struct MemoryGrant<'a> {
    budget: &'a MemoryBudget,
    bytes: u64,
}

impl MemoryBudget {
    /// A budget of `limit` bytes.
    pub fn new(limit: u64) -> MemoryBudget {
        MemoryBudget {
            limit,
            used: Mutex::new(0),
            freed: Condvar::new(),
        }
    }

    /// The limit.
    pub fn limit(&self) -> u64 {
        self.limit
    }

    /// Wait until `bytes` fit beside what running tasks hold, then hold them. `what` names the task for
    /// the error when it can never fit.
    pub fn acquire(&self, what: &str, bytes: u64) -> Result<MemoryGrant<'_>> {
        if bytes > self.limit {
            return Err(Error::Memory {
                what: what.to_string(),
                needed: bytes,
                limit: self.limit,
            });
        }
        let mut used = self.used.lock().unwrap_or_else(|p| p.into_inner());
        while *used + bytes > self.limit {
            used = self.freed.wait(used).unwrap_or_else(|p| p.into_inner());
        }
        *used += bytes;
        Ok(MemoryGrant { budget: self, bytes })
    }

    /// Bytes held now.
    pub fn in_use(&self) -> u64 {
        *self.used.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl Drop for MemoryGrant<'_> {
    fn drop(&mut self) {
        let mut used = self.budget.used.lock().unwrap_or_else(|p| p.into_inner());
        *used -= self.bytes;
        self.budget.freed.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;
    use std::sync::atomic::{AtomicU64, Ordering};

    #[test]
    fn never_exceeds_the_limit_and_refuses_what_cannot_fit() {
        let b = MemoryBudget::new(100);
        let peak = AtomicU64::new(0);
        let sizes: Vec<u64> = (0..64).map(|i| 10 + (i * 37) % 60).collect();
        sizes.par_iter().for_each(|&s| {
            let _g = b.acquire("task", s).unwrap();
            peak.fetch_max(b.in_use(), Ordering::SeqCst);
            std::thread::sleep(std::time::Duration::from_micros(200));
        });
        assert!(peak.load(Ordering::SeqCst) <= 100);
        assert_eq!(b.in_use(), 0);
        let e = b.acquire("mesh 'dragon'", 101).err().unwrap().to_string();
        assert!(e.contains("dragon") && e.contains("101"), "{e}");
    }
}
