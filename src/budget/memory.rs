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

/// Working sets in bytes, each derived from the data structures it counts. Scene-wide stages (the import's
/// scene graph, in [`crate::ingest::gltf`]'s census) are checked once before they start; per-mesh steps
/// take their estimate from a [`MemoryBudget`].
pub mod estimate {
    use crate::store::{Generation, MeshEntry};

    /// Fixed part of a per-mesh step: buffers, readers and the thread's allocator caches.
    const FIXED: u64 = 1 << 20;

    /// Decimating a mesh of `vertices` and `triangles` (pre-decimation, and each reduction): per vertex
    /// the mesh (position, normal, uv: 32 B), the welded-position map and vertex kinds (8 B), the quadric
    /// (10 f64, 80 B), the half-edge adjacency's vertex side (~6 half-edges a vertex at 16 B, 96 B),
    /// the collapse heap entry and its handle (24 B), the history (8 B) and the output mesh and its index
    /// remap (~72 B): 320 B; per triangle the indices (12 B) and its three half-edges with twins and
    /// face links (~60 B), the source-triangle map and the output triangles (~48 B): 120 B.
    pub fn decimation(vertices: u64, triangles: u64) -> u64 {
        vertices * 320 + triangles * 120 + FIXED
    }

    /// Reading one source mesh's importance and geometry to compute its budget importance `B(M)`:
    /// positions (12 B) and a share of the file buffers per vertex, indices (12 B), the four face
    /// accumulators (8 B each) and face areas (8 B) per triangle, rounded up to 64 B each.
    pub fn importance_reading(vertices: u64, triangles: u64) -> u64 {
        vertices * 64 + triangles * 64 + FIXED
    }

    /// Reducing the original `e` driven by the importance of a source mesh of `(vertices, triangles)`:
    /// the decimation, then `D` and the collapse map per original vertex (two u32 and one f64: 24 B), and
    /// the source mesh's geometry, densities and `I(V)` (40 B a vertex, 64 B a triangle).
    pub fn reduction(e: &MeshEntry, source: Option<(u64, u64)>) -> u64 {
        let extra = source.map_or(0, |(v, t)| e.vertex_count * 24 + v * 40 + t * 64);
        decimation(e.vertex_count, e.triangle_count) + extra
    }

    /// Holding a scene in memory as the path tracer's [`crate::trace::ProxyScene`] (gathering and
    /// rendering): per triangle the indices (12 B), the face normal share, the BVH (about two nodes of
    /// 32 B and the primitive index) and the tracer's per-face data: 96 B; per vertex position and normal
    /// (24 B) and its share of the mesh buffers: 32 B. Measured: 109 B a triangle all told on a
    /// 7.5M-triangle proxy with two triangles a vertex.
    pub fn scene(vertices: u64, triangles: u64) -> u64 {
        triangles * 96 + vertices * 32
    }

    /// [`scene`] for every mesh of generation `g`.
    pub fn proxy_scene(g: &Generation) -> u64 {
        g.meshes.iter().map(|m| scene(m.vertex_count, m.triangle_count)).sum()
    }

    /// Vertices of a proxy that fits in `memory_limit` with room to spare: importance is gathered on the
    /// whole proxy at once, and it gets half the limit, at [`scene`]'s cost of a vertex with the two
    /// triangles a closed mesh has per vertex.
    pub fn proxy_vertices_fitting(memory_limit: u64) -> u64 {
        memory_limit / 2 / (2 * 96 + 32)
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
