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
            return Err(Error::memory(what, bytes, self.limit));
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

    /// What a proxy triangle keeps in memory, and the scratch of building its BVH (see [`proxy_scene`]).
    const PROXY_TRIANGLE: u64 = 96;
    const BVH_BUILDING: u64 = 96;

    /// Decimating a mesh of `vertices` and `triangles` (pre-decimation, and each reduction): the mesh as
    /// flat arrays (position, normal, uv: 32 B a vertex; indices: 12 B a triangle), its half-edge topology
    /// (three half-edges a triangle with twin and face links, the vertex fans and the welded-position map),
    /// a quadric a vertex (10 f64), the collapse heap with a handle a vertex, the history, and the output
    /// mesh beside the input while it is written. Measured on the horse (48k vertices, 97k triangles):
    /// 21.7 MB, 1.3 times below this.
    pub fn decimation(vertices: u64, triangles: u64) -> u64 {
        vertices * 320 + triangles * 120 + FIXED
    }

    /// Reading one source mesh's importance and geometry to compute its budget importance `B(M)`:
    /// positions (12 B a vertex) and indices (12 B a triangle), the four face accumulators (32 B) and face
    /// areas (8 B) a triangle, rounded up to 64 B each for the readers' buffers.
    pub fn importance_reading(vertices: u64, triangles: u64) -> u64 {
        vertices * 64 + triangles * 64 + FIXED
    }

    /// Reducing the original `e` driven by the importance of a source mesh of `(vertices, triangles)`:
    /// the decimation, then `D` and the collapse map per original vertex (an f64 and two u32: 24 B), and
    /// the source mesh's geometry, densities and `I(V)` (40 B a vertex, 64 B a triangle). Measured on the
    /// horse from a 10% proxy: 22.5 MB, 1.34 times below this.
    pub fn reduction(e: &MeshEntry, source: Option<(u64, u64)>) -> u64 {
        let extra = source.map_or(0, |(v, t)| e.vertex_count * 24 + v * 40 + t * 64);
        decimation(e.vertex_count, e.triangle_count) + extra
    }

    /// Holding generation `g` in memory as the path tracer's [`crate::trace::ProxyScene`], for gathering
    /// importance on it or rendering it. What stays: per vertex its position and normal (24 B), and for the
    /// meshes that have them two texture coordinate sets and a colour (28 B; priced for every vertex, since
    /// the counts alone do not say which meshes have them), per triangle its indices (12 B) and its share of
    /// the BVH (the 8-wide nodes and the leaves' 4-wide triangle blocks, which name each triangle's instance
    /// and face: 52 B on the dragon before the instance was added, about 56 B now), rounded to 56 B a vertex
    /// and 96 B a triangle. What comes and goes: building a BVH takes ~90 B a triangle of scratch at its peak
    /// (the triangles' boxes and centres, the order and the binary nodes of the binned SAH build, twice at a
    /// join of its parallel halves) before the 56 B it keeps exist: 96 B priced beside those, for every
    /// triangle, since the flat BVH is built over all the meshes placed once at once and the counts alone do
    /// not say which those are; gathering takes the scene's totals, four accumulators a face (32 B), twice
    /// with `--iterations auto` (its two checkerboard halves), with the per-mesh tables and the noise check's
    /// face areas (8 B): 80 B a face, and for each band of rows in flight only the faces its paths reached
    /// (sparse). The larger of the two is added.
    pub fn proxy_scene(g: &Generation) -> u64 {
        let kept: u64 = g
            .meshes
            .iter()
            .map(|m| m.vertex_count * 56 + m.triangle_count * PROXY_TRIANGLE)
            .sum();
        let triangles: u64 = g.meshes.iter().map(|m| m.triangle_count).sum();
        let building = triangles * BVH_BUILDING;
        let gathering = 80 * triangles;
        kept + building.max(gathering) + FIXED
    }

    /// Vertices of a proxy that fits in `memory_limit`: importance is gathered on the whole proxy at once.
    /// A proxy vertex is [`proxy_scene`]'s 56 B with the two triangles a closed mesh has per vertex, each
    /// kept (96 B) and built (96 B).
    pub fn proxy_vertices_fitting(memory_limit: u64) -> u64 {
        memory_limit.saturating_sub(FIXED) / (56 + 2 * (PROXY_TRIANGLE + BVH_BUILDING))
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
