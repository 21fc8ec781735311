//! Memory maps: the one place with `unsafe` for them.
//!
//! Store files and scene files are read through read-only maps, and pages already processed are dropped
//! from the resident set so that streaming a file of any size keeps memory flat.

use std::fs::File;
use std::path::Path;

pub use memmap2::Mmap;

use crate::error::{IoContext, Result};

/// Memory-map `path` for reading.
pub fn map_file(path: &Path) -> Result<Mmap> {
    map_open(&File::open(path).at(path)?, path)
}

/// Memory-map the open file `file` (opened from `path`) for reading.
pub fn map_open(file: &File, path: &Path) -> Result<Mmap> {
    // SAFETY: the mapping is only ever read. Store files are written once, fsynced, and only then listed
    // by a manifest; nothing writes to a listed file afterwards, so their bytes do not change while
    // mapped (and checksums catch a file changed behind our back before it is decoded). Input scene files
    // are the user's, which meshlight never writes; if another program truncated one while mapped, reading
    // the lost pages would raise SIGBUS, the accepted risk of mapping an input file.
    unsafe { Mmap::map(file) }.at(path)
}

/// Drop the pages of `map[start..end]` from the resident set once they have been processed, so that
/// streaming a large mapped file does not grow memory (the bytes fault back in from the file if read again).
/// Only whole pages inside the range are dropped.
pub fn release(map: &Mmap, start: usize, end: usize) {
    let page = 4096;
    let a = start.div_ceil(page) * page;
    let b = end.min(map.len()) / page * page;
    if b > a {
        // SAFETY: DontNeed on a read-only, file-backed shared mapping only drops page-table entries; the
        // next access reads the same bytes from the file again. Nothing holds a reference that relies on
        // the pages staying resident.
        let _ = unsafe { map.unchecked_advise_range(memmap2::UncheckedAdvice::DontNeed, a, b - a) };
    }
}

/// Give the allocator's free memory back to the system (glibc's `malloc_trim`): between the stages of a
/// job, so that one stage's freed working set does not stay resident under the next one's. glibc keeps
/// freed heap memory (its mmap threshold rises after large blocks are freed, so later large blocks come
/// from the heap); on the 40M-triangle mesh at `--memory-limit 512MiB` the reduction after importance
/// peaked at 565 MiB of RSS without this and 418 MiB with the threshold held fixed. Lives here, beside
/// the maps, as the other call that tells the kernel which pages may go.
pub fn trim_heap() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only returns free memory of the allocator's own arenas to the kernel; it reads
    // and writes no memory the program holds.
    unsafe {
        libc::malloc_trim(0);
    }
}
