//! The memory model (`src/budget/memory.rs`, `estimate`) against the measured peak of each step it
//! estimates, on a real mesh (the Cyberware horse, 48k vertices): every estimate must be at least the peak
//! the step allocates, and at most 1.5 times it, so that the memory limit is kept without idling the
//! machine. The peak is counted by a global allocator that wraps the system's, which is why this is a test
//! binary of its own: nothing else runs in it while a step is measured.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use meshlight::budget::estimate;
use meshlight::importance::GatherOptions;
use meshlight::ingest::{import, ImportOptions};
use meshlight::job::predecimate::{self, Target};
use meshlight::job::reduce::{self, Mode};
use meshlight::store::Store;
use meshlight::trace::{render, ProxyScene, RenderOptions};

/// The system allocator, counting the bytes held now and the most held since the last reset.
struct Counting;

static HELD: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

fn add(n: usize) {
    let now = HELD.fetch_add(n, Ordering::Relaxed) + n;
    PEAK.fetch_max(now, Ordering::Relaxed);
}

// SAFETY: every call is passed to the system allocator unchanged; only counters are updated beside it.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            add(layout.size());
        }
        p
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            add(layout.size());
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        HELD.fetch_sub(layout.size(), Ordering::Relaxed);
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            // The old and the new block exist together while the contents are copied.
            add(new_size);
            HELD.fetch_sub(layout.size(), Ordering::Relaxed);
        }
        p
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Bytes `f` allocated at its peak beyond what was held when it started, and its result.
fn peak_of<T>(f: impl FnOnce() -> T) -> (u64, T) {
    let base = HELD.load(Ordering::Relaxed);
    PEAK.store(base, Ordering::Relaxed);
    let out = f();
    ((PEAK.load(Ordering::Relaxed) - base) as u64, out)
}

fn check(what: &str, estimate: u64, peak: u64) {
    let ratio = estimate as f64 / peak as f64;
    eprintln!("{what}: estimate {estimate} B, peak {peak} B, ratio {ratio:.2}");
    assert!(
        (1.0..=1.5).contains(&ratio),
        "{what}: the estimate {estimate} B is {ratio:.2} times the measured peak {peak} B (must be 1 to 1.5)"
    );
}

#[test]
fn every_estimate_bounds_its_measured_peak_within_one_and_a_half() {
    // One worker: the steps measured are the per-mesh ones, one mesh at a time.
    rayon::ThreadPoolBuilder::new().num_threads(1).build_global().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/ply-horse.ply");
    let st = dir.path().join("store");
    let quiet = ImportOptions {
        quiet: true,
        ..Default::default()
    };
    import(&scene, &st, &quiet).unwrap();
    let mut store = Store::open_for_write(&st).unwrap();
    let e0 = store.generation(Some(0)).unwrap().meshes[0].clone();

    // Pre-decimation of the one mesh to 10% of its vertices.
    let (peak, r) = peak_of(|| {
        predecimate::run(
            &mut store,
            &predecimate::Options {
                target: Target::Reduction(0.9),
                vertex_threshold: 100,
                memory_limit: 1 << 34,
                quiet: true,
            },
        )
        .unwrap()
    });
    check(
        "decimation",
        estimate::decimation(e0.vertex_count, e0.triangle_count),
        peak,
    );
    let proxy = store.generation(Some(r.generation)).unwrap().clone();

    // The proxy in memory as the tracer's scene, and a gathering on it (`auto`, the default: two halves).
    let gather = GatherOptions {
        iterations: meshlight::importance::Iterations::Auto,
        width: 32,
        height: 24,
        ..Default::default()
    };
    let (peak, r) = peak_of(|| meshlight::job::importance::run(&mut store, Some(proxy.id), &gather, u64::MAX).unwrap());
    check("proxy scene and gathering", estimate::proxy_scene(&proxy), peak);
    let source = r.generation;

    // Reducing the original driven by that importance.
    let pe = &proxy.meshes[0];
    let (peak, _) = peak_of(|| {
        reduce::run(
            &mut store,
            &reduce::Options {
                target: Target::Reduction(0.9),
                mode: Mode::Full,
                weights: Default::default(),
                source: Some(source),
                vertex_threshold: 100,
                min_vertices: 4,
                cull_invisible: false,
                memory_limit: 1 << 34,
                quiet: true,
                stage: "reduce".into(),
                allow_untraced: true,
                known_floors: Vec::new(),
                reduce_emitters: false,
            },
        )
        .unwrap()
    });
    let reduction = estimate::reduction(&e0, Some((pe.vertex_count, pe.triangle_count)))
        .max(estimate::importance_reading(pe.vertex_count, pe.triangle_count));
    check("reduction", reduction, peak);

    // The original in memory for the report's render.
    let g0 = store.generation(Some(0)).unwrap().clone();
    let (peak, _) = peak_of(|| {
        let s = ProxyScene::load(&store, Some(0)).unwrap();
        render(
            &s,
            &RenderOptions {
                width: 32,
                height: 24,
                spp: 1,
                ..Default::default()
            },
        )
    });
    check("original scene for rendering", estimate::proxy_scene(&g0), peak);
}
