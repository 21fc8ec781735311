//! Position welding: which vertices are one topological vertex, and the wedge rings linking them.
//!
//! Two vertices are one topological vertex when their positions are bit-identical, with `-0.0` taken as
//! `+0.0` (the two compare equal, and a crack between them would be invisible). Only vertices that some
//! triangle uses take part: an unreferenced vertex stays on its own, so that it can never become the
//! representative of a position whose faces it does not touch.
//!
//! The lookup is open addressing over vertex ids (linear in the vertex count), not a map of keys: the
//! vertices are partitioned by hash first so that each part's table stays in cache.

/// The bits of a float with negative zero folded onto positive zero.
#[inline]
fn bits(x: f32) -> u32 {
    if x == 0.0 {
        0
    } else {
        x.to_bits()
    }
}

#[inline]
fn mix(h: u64, x: u32) -> u64 {
    // A multiply-xorshift step; ids of grid-like positions differ only in a few mantissa bits, so the
    // high bits of the product are folded back down.
    let h = (h ^ x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    h ^ (h >> 29)
}

/// Which vertices some triangle uses.
pub fn referenced(vertex_count: usize, triangles: &[[u32; 3]]) -> Vec<bool> {
    let mut used = vec![false; vertex_count];
    for t in triangles {
        for &v in t {
            used[v as usize] = true;
        }
    }
    used
}

/// Group vertices by a key: `out[v]` is the first vertex (smallest id) among the referenced vertices
/// with the same key as v; unreferenced vertices map to themselves. `hash(v)` and `eq(a, b)` define the key.
///
/// Two passes for cache locality: the referenced vertices are first partitioned by the top bits of
/// their hash (a counting sort, stable, so ids stay increasing within a part), then each part is
/// grouped through a small open-addressing table that stays in cache, instead of one table over all
/// vertices where every lookup is a miss.
fn group(used: &[bool], hash: impl Fn(u32) -> u64, eq: impl Fn(u32, u32) -> bool) -> Vec<u32> {
    let n = used.len();
    let mut out: Vec<u32> = (0..n as u32).collect();
    let count = used.iter().filter(|&&u| u).count();
    // About 2048 vertices per part.
    let bits = (usize::BITS - (count / 2048).leading_zeros()).min(12);
    let parts = 1usize << bits;
    let part_of = |h: u64| if bits == 0 { 0 } else { (h >> (64 - bits)) as usize };
    let mut hashes = vec![0u64; n];
    let mut start = vec![0u32; parts + 1];
    for v in 0..n {
        if used[v] {
            let h = hash(v as u32);
            hashes[v] = h;
            start[part_of(h) + 1] += 1;
        }
    }
    for i in 0..parts {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut order = vec![0u32; count];
    for v in 0..n {
        if used[v] {
            let p = part_of(hashes[v]);
            order[fill[p] as usize] = v as u32;
            fill[p] += 1;
        }
    }
    let mut table: Vec<u32> = Vec::new();
    for p in 0..parts {
        let members = &order[start[p] as usize..start[p + 1] as usize];
        let buckets = (members.len() + members.len() / 4 + 1).next_power_of_two();
        let mask = buckets - 1;
        table.clear();
        table.resize(buckets, u32::MAX);
        for &v in members {
            let mut b = (hashes[v as usize] as usize) & mask;
            loop {
                let e = table[b];
                if e == u32::MAX {
                    table[b] = v;
                    break;
                }
                if hashes[e as usize] == hashes[v as usize] && eq(e, v) {
                    out[v as usize] = e;
                    break;
                }
                // Buckets outnumber the part's vertices, so an empty bucket is always found.
                b = (b + 1) & mask;
            }
        }
    }
    out
}

/// `remap[v]`: the first referenced vertex with v's position (v itself for unreferenced vertices).
pub fn position_remap(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Vec<u32> {
    let used = referenced(positions.len(), triangles);
    let key = |v: u32| {
        let p = &positions[v as usize];
        [bits(p[0]), bits(p[1]), bits(p[2])]
    };
    group(
        &used,
        |v| key(v).iter().fold(0x243F_6A88_85A3_08D3, |h, &x| mix(h, x)),
        |a, b| key(a) == key(b),
    )
}

/// `out[v]`: the first referenced vertex whose position, normal and texture coordinates are all
/// bit-identical to v's, and whose other attributes are too (`extras`: a hash of them per vertex,
/// [`crate::mesh::Mesh::extras_key`]), v itself for unreferenced vertices. Such vertices are
/// indistinguishable, so the decimator merges them before anything else, which turns spurious seams into
/// plain vertices; vertices that differ only in a colour or skin weight stay apart (a seam).
pub fn duplicate_remap(
    positions: &[[f32; 3]],
    normals: Option<&[[f32; 3]]>,
    uvs: Option<&[[f32; 2]]>,
    extras: Option<&[u64]>,
    triangles: &[[u32; 3]],
) -> Vec<u32> {
    let used = referenced(positions.len(), triangles);
    let key = |v: u32| {
        let i = v as usize;
        let p = &positions[i];
        let n = normals.map_or([0.0; 3], |n| n[i]);
        let t = uvs.map_or([0.0; 2], |t| t[i]);
        let e = extras.map_or(0, |e| e[i]);
        [
            bits(p[0]),
            bits(p[1]),
            bits(p[2]),
            bits(n[0]),
            bits(n[1]),
            bits(n[2]),
            bits(t[0]),
            bits(t[1]),
            e as u32,
            (e >> 32) as u32,
        ]
    };
    group(
        &used,
        |v| key(v).iter().fold(0x1319_8A2E_0370_7344, |h, &x| mix(h, x)),
        |a, b| key(a) == key(b),
    )
}

/// The wedge ring of a remap: `wedge[v]` is the next vertex of v's group, cyclically; `wedge[v] == v`
/// for a vertex alone at its position.
pub fn wedge_ring(remap: &[u32]) -> Vec<u32> {
    let mut wedge: Vec<u32> = (0..remap.len() as u32).collect();
    for v in 0..remap.len() {
        let r = remap[v] as usize;
        if r != v {
            // Splice v in right after the representative.
            wedge[v] = wedge[r];
            wedge[r] = v as u32;
        }
    }
    wedge
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn welds_identical_positions_and_folds_negative_zero() {
        let p = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [-0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0], // unreferenced
        ];
        let t = [[0, 1, 4], [2, 4, 3]];
        let r = position_remap(&p, &t);
        assert_eq!(r, vec![0, 1, 0, 1, 4, 5]);
        let w = wedge_ring(&r);
        assert_eq!(w, vec![2, 3, 0, 1, 4, 5]);
    }

    #[test]
    fn rings_of_three() {
        let r = vec![0, 0, 2, 0];
        let w = wedge_ring(&r);
        // 0 -> 3 -> 1 -> 0
        let mut v = 0;
        let mut seen = vec![];
        loop {
            seen.push(v);
            v = w[v as usize];
            if v == 0 {
                break;
            }
        }
        seen.sort();
        assert_eq!(seen, vec![0, 1, 3]);
        assert_eq!(w[2], 2);
    }

    #[test]
    fn many_parts_group_like_one_table() {
        // Enough vertices for several parts; every position used three times, ids interleaved.
        let m = 20_000u32;
        let p: Vec<[f32; 3]> = (0..3 * m).map(|i| [(i % m) as f32, 0.5, -((i % m) as f32)]).collect();
        let t: Vec<[u32; 3]> = (0..m).map(|i| [i, i + m, i + 2 * m]).collect();
        let r = position_remap(&p, &t);
        for (v, &g) in r.iter().enumerate() {
            assert_eq!(g, v as u32 % m);
        }
    }

    #[test]
    fn duplicates_need_every_attribute_equal() {
        let p = [[0.0; 3], [0.0; 3], [0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let uv = [[0.0, 0.0], [0.0, 0.0], [0.5, 0.0], [0.0, 0.0], [0.0, 0.0]];
        let t = [[0, 3, 4], [1, 3, 4], [2, 3, 4]];
        assert_eq!(duplicate_remap(&p, None, Some(&uv), None, &t), vec![0, 0, 2, 3, 4]);
        assert_eq!(duplicate_remap(&p, None, None, None, &t), vec![0, 0, 0, 3, 4]);
        // An attribute the decimator does not read (its hash per vertex) keeps vertices apart too.
        let extras = [7, 8, 7, 0, 0];
        assert_eq!(duplicate_remap(&p, None, None, Some(&extras), &t), vec![0, 1, 0, 3, 4]);
    }
}
