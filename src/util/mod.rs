//! Small shared helpers: progress reporting, memory sizes, memory maps.

#[allow(unsafe_code)]
pub mod mmap;
pub mod scratch;

use std::io::IsTerminal;

use indicatif::{ProgressBar, ProgressStyle};

/// A progress bar on stderr, shown only when stderr is a terminal and the user did not ask for quiet.
#[derive(Clone)]
pub struct Progress(Option<ProgressBar>);

impl Progress {
    /// No progress output.
    pub fn hidden() -> Progress {
        Progress(None)
    }

    /// A bar of `total` units (bytes when `bytes`), labelled `label`.
    pub fn new(label: &str, total: u64, bytes: bool, quiet: bool) -> Progress {
        if quiet || !std::io::stderr().is_terminal() {
            return Progress(None);
        }
        let template = if bytes {
            "{msg:>12} [{bar:40}] {bytes}/{total_bytes} {bytes_per_sec} eta {eta}"
        } else {
            "{msg:>12} [{bar:40}] {pos}/{len} eta {eta}"
        };
        let bar = ProgressBar::new(total);
        bar.set_style(
            ProgressStyle::with_template(template)
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        bar.set_message(label.to_string());
        Progress(Some(bar))
    }

    /// Set the position.
    pub fn set(&self, pos: u64) {
        if let Some(b) = &self.0 {
            b.set_position(pos);
        }
    }

    /// Advance by `n`.
    pub fn inc(&self, n: u64) {
        if let Some(b) = &self.0 {
            b.inc(n);
        }
    }

    /// Change the total.
    pub fn set_total(&self, total: u64) {
        if let Some(b) = &self.0 {
            b.set_length(total);
        }
    }

    /// Print a line above the bar (or to stderr when there is no bar).
    pub fn println(&self, msg: &str) {
        match &self.0 {
            Some(b) => b.println(msg),
            None => eprintln!("{msg}"),
        }
    }

    /// Remove the bar.
    pub fn finish(&self) {
        if let Some(b) = &self.0 {
            b.finish_and_clear();
        }
    }
}

/// `path` made absolute with every existing part resolved (links followed, `..` applied), so that two
/// spellings of one place compare equal even when the last parts do not exist yet.
pub fn resolved(path: &std::path::Path) -> std::path::PathBuf {
    use std::path::{Component, PathBuf};
    let abs = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir().unwrap_or_default().join(path)
    };
    // Canonicalise the longest prefix that exists, then apply the rest lexically.
    let comps: Vec<Component> = abs.components().collect();
    for split in (0..=comps.len()).rev() {
        let head: PathBuf = comps[..split].iter().collect();
        if let Ok(mut p) = std::fs::canonicalize(&head) {
            for c in &comps[split..] {
                match c {
                    Component::ParentDir => {
                        p.pop();
                    }
                    Component::CurDir => {}
                    c => p.push(c),
                }
            }
            return p;
        }
    }
    abs
}

/// Whether `inner` is `outer` or lies inside it (both [`resolved`] first).
pub fn is_within(inner: &std::path::Path, outer: &std::path::Path) -> bool {
    resolved(inner).starts_with(resolved(outer))
}

/// Name of the environment variable that stands in for the free disk space (bytes), so that tests can
/// see a full disk without filling one.
pub const TEST_FREE_DISK: &str = "MESHLIGHT_TEST_FREE_DISK";

/// Bytes free for an unprivileged writer on the file system holding `path` (its nearest existing
/// ancestor), if the system says.
pub fn free_disk_bytes(path: &std::path::Path) -> Option<u64> {
    if let Some(n) = std::env::var(TEST_FREE_DISK).ok().and_then(|v| v.parse().ok()) {
        return Some(n);
    }
    let mut p = resolved(path);
    while !p.exists() {
        if !p.pop() {
            return None;
        }
    }
    let st = rustix::fs::statvfs(&p).ok()?;
    Some(st.f_bavail.saturating_mul(st.f_frsize))
}

/// Parse a memory size such as `512MiB`, `2GiB`, `1.5G`, `1000000` (bytes).
pub fn parse_size(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let split = t.find(|c: char| !(c.is_ascii_digit() || c == '.')).unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let n: f64 = num
        .parse()
        .map_err(|_| format!("'{s}' is not a size (e.g. 512MiB, 2GiB)"))?;
    let mult: f64 = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1.0,
        "k" | "kb" => 1e3,
        "kib" => 1024.0,
        "m" | "mb" => 1e6,
        "mib" => 1024.0 * 1024.0,
        "g" | "gb" => 1e9,
        "gib" => 1024.0 * 1024.0 * 1024.0,
        "t" | "tb" => 1e12,
        "tib" => 1024f64.powi(4),
        u => {
            return Err(format!(
                "'{s}': unknown unit '{u}' (use B, KiB, MiB, GiB, TiB or KB, MB, GB, TB)"
            ))
        }
    };
    let v = n * mult;
    if !v.is_finite() || v < 1.0 {
        return Err(format!("'{s}' is not a positive size"));
    }
    Ok(v as u64)
}

/// Physical memory of the machine in bytes, if it can be read.
pub fn physical_memory() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = s.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// The default `--memory-limit`: inside a Slurm allocation, what it grants ([`slurm_memory`]); else half
/// the physical memory (2 GiB where it cannot be read).
pub fn default_memory_limit() -> u64 {
    slurm_memory(|k| std::env::var(k).ok()).unwrap_or_else(|| physical_memory().map_or(2 << 30, |m| m / 2))
}

/// The memory a Slurm job step may use, from its environment (`var` reads it): `SLURM_MEM_PER_NODE`, or
/// `SLURM_MEM_PER_CPU` times the CPUs on the node (`SLURM_CPUS_ON_NODE`), both in MiB as Slurm writes
/// them (`--mem`, `--mem-per-cpu`). Slurm kills a step over its allocation (cgroup), and meshlight's
/// estimates keep its peak near its limit, so the limit is 15/16 of the allocation: room for the
/// binary, the thread stacks and the estimates' error.
pub fn slurm_memory(var: impl Fn(&str) -> Option<String>) -> Option<u64> {
    let mib = |k: &str| var(k).and_then(|v| v.trim().parse::<u64>().ok()).filter(|&v| v > 0);
    let total = match mib("SLURM_MEM_PER_NODE") {
        Some(m) => m,
        None => mib("SLURM_MEM_PER_CPU")? * mib("SLURM_CPUS_ON_NODE").unwrap_or(1),
    };
    Some((total << 20) / 16 * 15)
}

/// The `--mem` (MiB) a Slurm task asks for to run with `memory_limit`: the inverse of [`slurm_memory`].
pub fn slurm_mem_mib(memory_limit: u64) -> u64 {
    (memory_limit * 16).div_ceil(15).div_ceil(1 << 20)
}

/// Human-readable bytes.
pub fn human_bytes(n: u64) -> String {
    const UNITS: [&str; 5] = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut v = n as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < UNITS.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{n} B")
    } else {
        format!("{v:.1} {}", UNITS[u])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_memory_limit_comes_from_a_slurm_allocation() {
        let env = |pairs: &'static [(&'static str, &'static str)]| {
            move |k: &str| pairs.iter().find(|(n, _)| *n == k).map(|(_, v)| v.to_string())
        };
        assert_eq!(slurm_memory(env(&[("SLURM_MEM_PER_NODE", "1024")])), Some(960 << 20));
        assert_eq!(
            slurm_memory(env(&[("SLURM_MEM_PER_CPU", "512"), ("SLURM_CPUS_ON_NODE", "4")])),
            Some(1920 << 20)
        );
        // The node's figure wins; nothing, zero or junk is no allocation.
        assert_eq!(
            slurm_memory(env(&[("SLURM_MEM_PER_NODE", "16"), ("SLURM_MEM_PER_CPU", "512")])),
            Some(15 << 20)
        );
        for none in [
            &[][..],
            &[("SLURM_MEM_PER_NODE", "0")],
            &[("SLURM_MEM_PER_NODE", "lots")],
        ] {
            assert_eq!(slurm_memory(env(none)), None);
        }
    }

    #[test]
    fn sizes() {
        assert_eq!(parse_size("512MiB").unwrap(), 512 << 20);
        assert_eq!(parse_size("2GiB").unwrap(), 2 << 30);
        assert_eq!(parse_size("1.5k").unwrap(), 1500);
        assert_eq!(parse_size("77").unwrap(), 77);
        assert!(parse_size("12 parsecs").is_err());
        assert!(parse_size("").is_err());
        assert!(parse_size("0").is_err());
        assert_eq!(human_bytes(1536), "1.5 KiB");
    }
}
