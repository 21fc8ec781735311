//! Collapse histories (ALGORITHM.md sections 2 and 5; file layout `format/history.md`).
//!
//! A [`History`] is the ordered list of `(removed, kept)` vertex pairs that turned an original mesh into
//! its proxy, in original vertex ids. It is wedge-level: a collapse of a seam vertex records one pair per
//! wedge, so that every original vertex id that disappears appears exactly once as `removed`, and
//! `kept` is always a vertex that still exists at that point of the history.
//!
//! From it:
//! - [`History::representatives`]: the original vertex at the end of each vertex's chain (one reverse
//!   pass, O(n));
//! - [`History::proxy_map`]: original vertex -> proxy vertex index (the proxy keeps the surviving
//!   vertices in their original order);
//! - [`History::map_to_original`]: per-proxy-vertex values onto the original vertices;
//! - [`History::replay`]: the proxy rebuilt from the original mesh and the history alone.
//!
//! [`write()`] and [`read()`] store a history as a container file of kind [`crate::store::FileKind::History`].

mod codec;

pub use codec::{
    decode_pairs, encode_pairs, proxy_map_located, read, read_located, write, write_packable, HistoryMeta, PairWriter,
    STREAM_PAIRS,
};

use crate::error::{Error, Result};
use crate::mesh::Mesh;

/// An ordered collapse history over `original_vertex_count` vertices (module docs).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct History {
    vertex_count: u32,
    removed: Vec<u32>,
    kept: Vec<u32>,
}

impl History {
    /// An empty history over `vertex_count` vertices (at most `u32::MAX`, as in a [`Mesh`]).
    pub fn new(vertex_count: usize) -> History {
        History {
            vertex_count: u32::try_from(vertex_count).unwrap_or(u32::MAX),
            removed: Vec::new(),
            kept: Vec::new(),
        }
    }

    /// A checked history from its pairs: every id below `vertex_count`, `removed != kept`, no vertex
    /// removed twice, no pair keeping a vertex removed earlier. The error says which pair is wrong.
    pub fn from_pairs(vertex_count: usize, removed: Vec<u32>, kept: Vec<u32>) -> Result<History, String> {
        let vertex_count =
            u32::try_from(vertex_count).map_err(|_| format!("{vertex_count} vertices is past 32-bit ids"))?;
        if removed.len() != kept.len() {
            return Err(format!("{} removed ids but {} kept ids", removed.len(), kept.len()));
        }
        let h = History {
            vertex_count,
            removed,
            kept,
        };
        h.validate()?;
        Ok(h)
    }

    /// Check the invariants of [`History::from_pairs`] without allocating per original vertex (only per
    /// pair), so a history read from a file that claims a huge vertex count costs only its own size.
    pub fn validate(&self) -> Result<(), String> {
        let n = self.vertex_count;
        if self.removed.len() > n as usize {
            return Err(format!("{} collapses over only {n} vertices", self.removed.len()));
        }
        for (i, (&r, &k)) in self.removed.iter().zip(&self.kept).enumerate() {
            if r >= n || k >= n {
                return Err(format!(
                    "collapse {i} ({r} -> {k}) names a vertex past the {n} vertices"
                ));
            }
            if r == k {
                return Err(format!("collapse {i} removes vertex {r} onto itself"));
            }
        }
        let mut when: Vec<(u32, u32)> = self.removed.iter().enumerate().map(|(i, &r)| (r, i as u32)).collect();
        when.sort_unstable();
        if let Some(w) = when.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(format!(
                "vertex {} is removed twice (collapses {} and {})",
                w[0].0, w[0].1, w[1].1
            ));
        }
        for (i, &k) in self.kept.iter().enumerate() {
            if let Ok(j) = when.binary_search_by_key(&k, |e| e.0) {
                let at = when[j].1 as usize;
                if at < i {
                    return Err(format!(
                        "collapse {i} keeps vertex {k}, removed earlier by collapse {at}"
                    ));
                }
            }
        }
        Ok(())
    }

    /// Append a pair. The decimator only records collapses it made, which satisfy the invariants.
    pub(crate) fn push(&mut self, removed: u32, kept: u32) {
        debug_assert!(removed != kept && removed < self.vertex_count && kept < self.vertex_count);
        self.removed.push(removed);
        self.kept.push(kept);
    }

    /// Number of collapse pairs.
    pub fn len(&self) -> usize {
        self.removed.len()
    }

    /// Whether no vertex was removed.
    pub fn is_empty(&self) -> bool {
        self.removed.is_empty()
    }

    /// Removed vertex of each pair, in order.
    pub fn removed(&self) -> &[u32] {
        &self.removed
    }

    /// Kept vertex of each pair, in order.
    pub fn kept(&self) -> &[u32] {
        &self.kept
    }

    /// The pairs `(removed, kept)` in order.
    pub fn pairs(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        self.removed.iter().copied().zip(self.kept.iter().copied())
    }

    /// Vertices of the original mesh.
    pub fn original_vertex_count(&self) -> usize {
        self.vertex_count as usize
    }

    /// Vertices of the proxy: the original ones less those removed.
    pub fn proxy_vertex_count(&self) -> usize {
        self.vertex_count as usize - self.removed.len()
    }

    /// For every original vertex, the surviving original vertex at the end of its chain (itself if it was
    /// never removed). One reverse pass: when pair i is reached, its kept vertex's chain end is already
    /// known, because only later pairs can remove that vertex.
    pub fn representatives(&self) -> Vec<u32> {
        let mut end: Vec<u32> = (0..self.vertex_count).collect();
        for (&r, &k) in self.removed.iter().zip(&self.kept).rev() {
            end[r as usize] = end[k as usize];
        }
        end
    }

    /// The original ids of the proxy's vertices, increasing: proxy vertex `i` is original `survivors()[i]`.
    pub fn survivors(&self) -> Vec<u32> {
        let gone = self.removed_flags();
        (0..self.vertex_count).filter(|&v| !gone[v as usize]).collect()
    }

    fn removed_flags(&self) -> Vec<bool> {
        let mut gone = vec![false; self.vertex_count as usize];
        for &r in &self.removed {
            gone[r as usize] = true;
        }
        gone
    }

    /// For every original vertex, the index of the proxy vertex that represents it.
    pub fn proxy_map(&self) -> Vec<u32> {
        let gone = self.removed_flags();
        let mut index = vec![0u32; self.vertex_count as usize];
        let mut next = 0u32;
        for v in 0..self.vertex_count as usize {
            if !gone[v] {
                index[v] = next;
                next += 1;
            }
        }
        let mut end = self.representatives();
        for e in end.iter_mut() {
            *e = index[*e as usize];
        }
        end
    }

    /// Per-proxy-vertex values (one per proxy vertex, in proxy order) taken to every original vertex.
    pub fn map_to_original(&self, proxy_values: &[f32]) -> Result<Vec<f32>> {
        if proxy_values.len() != self.proxy_vertex_count() {
            return Err(Error::state(format!(
                "{} values for a proxy of {} vertices",
                proxy_values.len(),
                self.proxy_vertex_count()
            )));
        }
        Ok(self.proxy_map().iter().map(|&p| proxy_values[p as usize]).collect())
    }

    /// Rebuild the proxy from the original mesh: every corner follows its chain, triangles that end with a
    /// repeated vertex are dropped, the others keep their order, and the surviving vertices are renumbered
    /// in original order. Returns the proxy and, per proxy triangle, its index in `original`.
    pub fn replay(&self, original: &Mesh) -> Result<(Mesh, Vec<u32>)> {
        if original.vertex_count() != self.original_vertex_count() {
            return Err(Error::mesh(
                original.name(),
                format!(
                    "history is over {} vertices, the mesh has {}",
                    self.original_vertex_count(),
                    original.vertex_count()
                ),
            ));
        }
        let end = self.representatives();
        let mut tris = Vec::new();
        let mut source = Vec::new();
        for (i, t) in original.triangles().iter().enumerate() {
            let m = [end[t[0] as usize], end[t[1] as usize], end[t[2] as usize]];
            if m[0] != m[1] && m[1] != m[2] && m[0] != m[2] {
                tris.push(m);
                source.push(i as u32);
            }
        }
        Ok((original.compact(&self.survivors(), &tris), source))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> History {
        // 6 vertices: 5 -> 4, 4 -> 1, 2 -> 1, 0 -> 3
        History::from_pairs(6, vec![5, 4, 2, 0], vec![4, 1, 1, 3]).unwrap()
    }

    #[test]
    fn chains_end_at_survivors() {
        let h = sample();
        assert_eq!(h.representatives(), vec![3, 1, 1, 3, 1, 1]);
        assert_eq!(h.survivors(), vec![1, 3]);
        assert_eq!(h.proxy_map(), vec![1, 0, 0, 1, 0, 0]);
        assert_eq!(h.proxy_vertex_count(), 2);
        assert_eq!(
            h.map_to_original(&[10.0, 30.0]).unwrap(),
            vec![30.0, 10.0, 10.0, 30.0, 10.0, 10.0]
        );
        assert!(h.map_to_original(&[1.0]).is_err());
    }

    #[test]
    fn validation_names_the_bad_pair() {
        assert!(History::from_pairs(3, vec![0, 0], vec![1, 2])
            .unwrap_err()
            .contains("twice"));
        assert!(History::from_pairs(3, vec![0, 1], vec![1, 0])
            .unwrap_err()
            .contains("removed earlier"));
        assert!(History::from_pairs(3, vec![0], vec![3]).unwrap_err().contains("past"));
        assert!(History::from_pairs(3, vec![1], vec![1]).unwrap_err().contains("itself"));
        assert!(History::from_pairs(3, vec![1], vec![]).is_err());
        // Keeping a vertex that is removed later is fine.
        assert!(History::from_pairs(3, vec![0, 1], vec![1, 2]).is_ok());
    }

    #[test]
    fn replay_follows_chains_and_keeps_triangle_order() {
        // A quad 0 1 2 3 with a centre vertex 4; collapsing 4 -> 0 leaves two triangles.
        let p = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.5, 0.5, 0.0],
        ];
        let t = vec![[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]];
        let m = Mesh::new("q", p, None, None, t).unwrap();
        let h = History::from_pairs(5, vec![4], vec![0]).unwrap();
        let (proxy, src) = h.replay(&m).unwrap();
        assert_eq!(proxy.vertex_count(), 4);
        assert_eq!(proxy.triangles(), &[[1, 2, 0], [2, 3, 0]]);
        assert_eq!(src, vec![1, 2]);
        let wrong = History::new(4);
        assert!(wrong.replay(&m).is_err());
    }
}
