//! The arrays a traversal reads at random (wide BVH nodes, triangle blocks), kept on transparent huge
//! pages where the OS has them.
//!
//! Why: an incoherent ray visits a handful of nodes and leaf blocks scattered over tens of megabytes
//! (the dragon's BVH is about 50 MB). With 4 KiB pages nearly every one of those loads also misses the
//! TLB, and the page walk comes on top of the cache miss; a 2 MiB page covers 512 times as much. Embree
//! advises its BVH memory the same way (`madvise(MADV_HUGEPAGE)` in its `os_malloc`), so on a system
//! whose transparent huge pages are `madvise` only (the default of many distributions, and of the CI
//! machine) it ran on huge pages and meshlight did not. On the dragon (tools/bench_trace.sh, one thread,
//! the same rays, Embree in the same runs) this took incoherent closest hits from 0.72-0.76x Embree to
//! 0.79-0.88x, any hit from 0.71-0.74x to 0.81-0.88x and first two hits from 0.84-0.90x to 0.93-0.98x.
//!
//! An array of at least [`HUGE_PAGE`] bytes is copied into an anonymous mapping, at an offset aligned to
//! 2 MiB, that is advised `MADV_HUGEPAGE` before anything is written to it, so that its pages are
//! faulted in huge. A smaller array stays a `Vec`, as does any array whose mapping or advice fails
//! (another OS, a kernel without transparent huge pages); the contents are the same either way.

use std::ops::{Deref, DerefMut};

/// The huge page size this aims at (x86-64 and most AArch64 kernels), and the least array mapped.
pub(crate) const HUGE_PAGE: usize = 2 << 20;

/// A fixed-length array of plain values, on huge pages when it is large enough (module docs).
pub(crate) struct Paged<T: Copy> {
    repr: Repr<T>,
}

enum Repr<T> {
    Heap(Vec<T>),
    /// `len` values from byte `offset` of `map` (a multiple of [`HUGE_PAGE`] from its page-aligned
    /// start), all written when it was made.
    #[cfg(target_os = "linux")]
    Mapped {
        map: memmap2::MmapMut,
        offset: usize,
        len: usize,
        _values: std::marker::PhantomData<T>,
    },
}

impl<T: Copy> Default for Paged<T> {
    fn default() -> Self {
        Paged {
            repr: Repr::Heap(Vec::new()),
        }
    }
}

impl<T: Copy> Paged<T> {
    /// `values`, moved to huge pages when they fill at least one.
    pub(crate) fn from_vec(mut values: Vec<T>) -> Paged<T> {
        #[cfg(target_os = "linux")]
        if let Some(p) = Self::mapped(&values) {
            return p;
        }
        values.shrink_to_fit();
        Paged {
            repr: Repr::Heap(values),
        }
    }

    #[cfg(target_os = "linux")]
    fn mapped(values: &[T]) -> Option<Paged<T>> {
        let bytes = std::mem::size_of_val(values);
        // (A page-aligned mapping is aligned for any value type of alignment up to 4096.)
        if bytes < HUGE_PAGE || std::mem::align_of::<T>() > 4096 {
            return None;
        }
        // One huge page more than needed, so that the values can start on a huge page boundary; the
        // slack is never touched and so never backed by memory.
        let mut map = memmap2::MmapMut::map_anon(bytes.checked_add(HUGE_PAGE)?).ok()?;
        let base = map.as_ptr() as usize;
        let offset = base.next_multiple_of(HUGE_PAGE) - base;
        map.advise_range(memmap2::Advice::HugePage, offset, bytes).ok()?;
        // SAFETY: the destination, `bytes` bytes from `offset`, lies within the mapping (`offset <
        // HUGE_PAGE`), is aligned for `T` (2 MiB aligned) and does not overlap `values`; `T: Copy`, so a
        // bitwise copy is a copy.
        unsafe {
            std::ptr::copy_nonoverlapping(values.as_ptr(), map.as_mut_ptr().add(offset).cast::<T>(), values.len());
        }
        Some(Paged {
            repr: Repr::Mapped {
                map,
                offset,
                len: values.len(),
                _values: std::marker::PhantomData,
            },
        })
    }

    /// Whether the values are in a mapping advised for huge pages (whether the kernel backs it with them
    /// is its choice).
    pub(crate) fn is_mapped(&self) -> bool {
        !matches!(self.repr, Repr::Heap(_))
    }

    /// Bytes of memory it holds: a mapped array's values rounded up to whole huge pages, which is what
    /// huge pages back.
    pub(crate) fn memory_bytes(&self) -> u64 {
        match &self.repr {
            Repr::Heap(v) => (v.capacity() * std::mem::size_of::<T>()) as u64,
            #[cfg(target_os = "linux")]
            Repr::Mapped { len, .. } => (len * std::mem::size_of::<T>()).next_multiple_of(HUGE_PAGE) as u64,
        }
    }
}

impl<T: Copy> Deref for Paged<T> {
    type Target = [T];

    fn deref(&self) -> &[T] {
        match &self.repr {
            Repr::Heap(v) => v,
            // SAFETY: `len` values of `T` were written from `offset` when the mapping was made (see
            // `mapped`), aligned for `T`, and the mapping lives as long as `self`.
            #[cfg(target_os = "linux")]
            Repr::Mapped { map, offset, len, .. } => unsafe {
                std::slice::from_raw_parts(map.as_ptr().add(*offset).cast::<T>(), *len)
            },
        }
    }
}

impl<T: Copy> DerefMut for Paged<T> {
    fn deref_mut(&mut self) -> &mut [T] {
        match &mut self.repr {
            Repr::Heap(v) => v,
            // SAFETY: as in `deref`, and `&mut self` makes this the only reference into the mapping.
            #[cfg(target_os = "linux")]
            Repr::Mapped { map, offset, len, .. } => unsafe {
                std::slice::from_raw_parts_mut(map.as_mut_ptr().add(*offset).cast::<T>(), *len)
            },
        }
    }
}

impl<T: Copy> std::fmt::Debug for Paged<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Paged({} values{})",
            self.len(),
            if self.is_mapped() { ", mapped" } else { "" }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn large_arrays_are_mapped_on_a_huge_page_boundary_and_keep_their_values() {
        // Below one huge page: a Vec. At and above it (on Linux): a mapping, 2 MiB aligned.
        let small: Vec<[f32; 8]> = (0..1000).map(|i| [i as f32; 8]).collect();
        let p = Paged::from_vec(small.clone());
        assert!(!p.is_mapped());
        assert_eq!(&p[..], &small[..]);
        assert_eq!(p.memory_bytes(), 32_000);
        let n = HUGE_PAGE / 32 + 7;
        let large: Vec<[u32; 8]> = (0..n as u32).map(|i| [i, i ^ 0xdead_beef, 0, 1, 2, 3, 4, i]).collect();
        let mut p = Paged::from_vec(large.clone());
        assert_eq!(&p[..], &large[..]);
        #[cfg(target_os = "linux")]
        {
            assert!(p.is_mapped());
            assert_eq!(p.as_ptr() as usize % HUGE_PAGE, 0);
            assert_eq!(p.memory_bytes(), 2 * HUGE_PAGE as u64);
        }
        p[n - 1][0] = 9;
        assert_eq!(p[n - 1][0], 9);
        assert_eq!(p.len(), n);
        let empty = Paged::<u32>::from_vec(Vec::new());
        assert!(empty.is_empty() && !empty.is_mapped());
    }
}
