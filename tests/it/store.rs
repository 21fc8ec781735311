//! Store integration tests: commit protocol, crash leftovers, and every truncated or corrupted store file
//! rejected with the file named.

use std::path::Path;

use meshlight::scene::{Mesh, Node, Scene};
use meshlight::store::{MeshStatus, Store, MANIFEST};

fn tiny_scene() -> Scene {
    Scene {
        meshes: vec![Mesh { name: "tri".into() }, Mesh { name: "quad".into() }],
        nodes: vec![
            Node {
                mesh: Some(0),
                ..Default::default()
            },
            Node {
                mesh: Some(1),
                children: vec![2],
                ..Default::default()
            },
            Node {
                mesh: Some(1),
                ..Default::default()
            },
        ],
        roots: vec![0, 1],
        ..Default::default()
    }
}

fn make_store(dir: &Path) -> Store {
    let mut s = Store::create(dir, tiny_scene(), false).unwrap();
    let mut g = s.begin_generation("import", None, "{}").unwrap();
    let mut w = g.mesh_writer(0, "tri").unwrap();
    w.push_positions(&[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        .unwrap();
    w.push_triangles(&[[0, 1, 2]]).unwrap();
    g.add_geometry(0, w).unwrap();
    let mut w = g.mesh_writer(1, "quad").unwrap();
    w.push_positions(&[[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [1.0, 1.0, 1.0], [0.0, 1.0, 1.0]])
        .unwrap();
    w.push_uvs(&[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]).unwrap();
    w.push_triangles(&[[0, 1, 2], [0, 2, 3]]).unwrap();
    g.add_geometry(1, w).unwrap();
    s.commit(g).unwrap();
    s
}

fn open_and_read_all(dir: &Path) -> meshlight::Result<()> {
    let s = Store::open(dir)?;
    for g in &s.manifest().generations {
        for m in &g.meshes {
            let r = s.mesh_reader(m)?;
            r.verify()?;
            r.positions()?;
            r.sources()?;
            for k in 0..r.meta().attributes.len() {
                r.for_each_attribute_chunk(k, |_, _| Ok(()))?;
            }
        }
    }
    if let Some(d) = s.data()? {
        d.verify()?;
        for b in 0..s.scene().blobs.len() {
            d.read(b as u32)?;
        }
    }
    Ok(())
}

#[test]
fn a_store_reopens_with_what_was_committed() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("s");
    make_store(&d);
    let s = Store::open(&d).unwrap();
    assert_eq!(s.scene(), &tiny_scene());
    let g = s.generation(None).unwrap();
    assert_eq!(g.id, 0);
    assert_eq!(g.meshes[1].vertex_count, 4);
    assert_eq!(g.meshes[1].triangle_count, 2);
    assert_eq!(g.meshes[1].status, MeshStatus::Ok);
    let r = s.mesh_reader(&g.meshes[1]).unwrap();
    assert_eq!(r.triangles().unwrap(), vec![[0, 1, 2], [0, 2, 3]]);
    assert_eq!(r.uvs().unwrap()[2], [1.0, 1.0]);
    assert_eq!(s.scene().mesh_instances().len(), 3);
}

#[test]
fn a_second_writer_is_refused_and_an_existing_store_is_not_overwritten() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("s");
    let s = make_store(&d);
    let e = Store::open_for_write(&d).err().unwrap().to_string();
    assert!(e.contains("another meshlight process"), "{e}");
    drop(s);
    let e = Store::create(&d, tiny_scene(), false).err().unwrap();
    assert!(e.to_string().contains("already holds a store"), "{e}");
    assert_eq!(e.hint(), Some(meshlight::error::Hint::Force), "{e}");
    let foreign = dir.path().join("f");
    std::fs::create_dir_all(&foreign).unwrap();
    std::fs::write(foreign.join("thesis.tex"), "x").unwrap();
    let e = Store::create(&foreign, tiny_scene(), true).err().unwrap().to_string();
    assert!(e.contains("thesis.tex"), "{e}");
    assert!(foreign.join("thesis.tex").exists());
}

#[test]
fn an_uncommitted_generation_leaves_nothing_behind() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("s");
    let s = make_store(&d);
    // A crash in the middle of a stage: files written, manifest not replaced.
    let g = s.begin_generation("predecimate", Some(0), "{}").unwrap();
    let mut w = g.mesh_writer(0, "tri").unwrap();
    w.push_positions(&[[0.0; 3]]).unwrap();
    drop(w);
    std::fs::write(d.join("MANIFEST.tmp"), b"half").unwrap();
    drop(g);
    drop(s);
    assert!(d.join("g0001").exists());
    let before = std::fs::read(d.join(MANIFEST)).unwrap();
    let s = Store::open_for_write(&d).unwrap();
    assert!(!d.join("g0001").exists());
    assert!(!d.join("MANIFEST.tmp").exists());
    assert_eq!(s.manifest().generations.len(), 1);
    assert_eq!(std::fs::read(d.join(MANIFEST)).unwrap(), before);
}

/// A scene of small meshes and one large: the small ones are members of the generation's pack, the large
/// one its own file; what a resumed generation writes goes to a new pack; a pack no manifest lists is
/// removed like any leftover, and a user's file of another name stays.
#[test]
fn small_meshes_share_a_pack_and_a_large_one_has_its_own_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("s");
    let scene = Scene {
        meshes: (0..4).map(|i| Mesh { name: format!("m{i}") }).collect(),
        nodes: (0..4)
            .map(|i| Node {
                mesh: Some(i),
                ..Default::default()
            })
            .collect(),
        roots: vec![0, 1, 2, 3],
        ..Default::default()
    };
    let grid = |n: u32| -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        // Positions that do not compress, so the size follows the count.
        let p = (0..n * n)
            .map(|i| {
                let h = i.wrapping_mul(2_654_435_761);
                [(i % n) as f32, (i / n) as f32, (h >> 8) as f32 * 1e-7]
            })
            .collect();
        let t = (0..n - 1)
            .flat_map(|y| {
                (0..n - 1).flat_map(move |x| {
                    let v = y * n + x;
                    [[v, v + 1, v + n], [v + 1, v + n + 1, v + n]]
                })
            })
            .collect();
        (p, t)
    };
    let sizes = [2u32, 400, 3, 2];
    let write = |g: &meshlight::store::GenerationWriter, i: u32| {
        let (p, t) = grid(sizes[i as usize]);
        let mut w = g.mesh_writer(i, &format!("m{i}")).unwrap();
        w.push_positions(&p).unwrap();
        w.push_triangles(&t).unwrap();
        g.finish_geometry(i, w, None).unwrap().0
    };
    let mut s = Store::create(&d, scene, false).unwrap();
    let mut g = s.begin_generation("import", None, "{}").unwrap();
    for i in 0..4 {
        let e = write(&g, i);
        g.add(e);
    }
    let names: Vec<String> = g
        .generation()
        .meshes
        .iter()
        .map(|e| e.geometry.clone().unwrap())
        .collect();
    assert!(names[0].starts_with("g0000/p000000.pack#0+"), "{names:?}");
    assert_eq!(names[1], "g0000/m000001.geom");
    assert!(names[2].starts_with("g0000/p000000.pack#"), "{names:?}");
    s.commit(g).unwrap();
    // A stage that committed two meshes and was killed.
    let g = s.begin_generation("copy", Some(0), "{}").unwrap();
    let done = vec![write(&g, 0), write(&g, 1)];
    let new: Vec<String> = done.iter().map(|e| e.geometry.clone().unwrap()).collect();
    s.commit_progress(&g, "{}".into(), &done, &new, 0).unwrap();
    drop(g);
    drop(s);
    std::fs::write(d.join("g0001/p000007.pack"), "left by a crash").unwrap();
    std::fs::write(d.join("g0001/notes.txt"), "a user's file").unwrap();
    let mut s = Store::open_for_write(&d).unwrap();
    assert!(!d.join("g0001/p000007.pack").exists());
    assert!(d.join("g0001/notes.txt").exists());
    let pack = std::fs::read(d.join("g0001/p000000.pack")).unwrap();
    // Resumed, it never appends to the pack a manifest lists.
    let mut g = s.resume_generation("copy", Some(0), |_| true).unwrap().unwrap();
    for i in 2..4 {
        let e = write(&g, i);
        g.add(e);
    }
    let last = g
        .generation()
        .meshes
        .iter()
        .find(|e| e.mesh == 2)
        .unwrap()
        .geometry
        .clone()
        .unwrap();
    assert!(last.starts_with("g0001/p000001.pack#0+"), "{last}");
    s.commit(g).unwrap();
    assert_eq!(std::fs::read(d.join("g0001/p000000.pack")).unwrap(), pack);
    drop(s);
    open_and_read_all(&d).unwrap();
    let s = Store::open(&d).unwrap();
    for id in [0, 1] {
        let g = s.generation(Some(id)).unwrap();
        for (i, &n) in sizes.iter().enumerate() {
            let r = s.mesh_reader(&g.meshes[i]).unwrap();
            assert_eq!(r.positions().unwrap(), grid(n).0, "mesh {i}");
            assert_eq!(r.triangles().unwrap(), grid(n).1, "mesh {i}");
        }
    }
}

#[test]
fn every_truncated_or_flipped_store_file_is_rejected_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("s");
    drop(make_store(&d));
    // The two meshes are small: both are members of the generation's one pack, back to back.
    every_corruption_is_rejected(&d, &["MANIFEST", "scene.mls", "g0000/p000000.pack"]);
}

/// Every truncation and every flipped byte of each of `files` (in the store at `d`) makes
/// [`open_and_read_all`] fail with an error naming the file; restored, the store reads again.
fn every_corruption_is_rejected(d: &Path, files: &[&str]) {
    for f in files {
        let p = d.join(f);
        let good = std::fs::read(&p).unwrap();
        for n in 0..good.len() {
            std::fs::write(&p, &good[..n]).unwrap();
            let e = open_and_read_all(d).expect_err(&format!("{f} truncated to {n} bytes accepted"));
            assert!(e.to_string().contains(f.rsplit('/').next().unwrap()), "{e}");
        }
        for i in 0..good.len() {
            let mut b = good.clone();
            b[i] ^= 0x10;
            std::fs::write(&p, &b).unwrap();
            let e = open_and_read_all(d).expect_err(&format!("{f} with byte {i} flipped accepted"));
            assert!(e.to_string().contains(f.rsplit('/').next().unwrap()), "{e}");
        }
        std::fs::write(&p, &good).unwrap();
        open_and_read_all(d).unwrap();
    }
}

/// A store of version 2's new parts, imported from a GLB: a vertex colour attribute and an image in the
/// scene data file.
fn make_store_with_attributes_and_an_image(dir: &Path) {
    let mut bin: Vec<u8> = Vec::new();
    for p in [[0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
        bin.extend(p.iter().flat_map(|x| x.to_le_bytes()));
    }
    bin.extend([255u8, 0, 0, 255, 0, 255, 0, 255, 0, 0, 255, 255]);
    let image = b"\x89PNG\r\n\x1a\nnot really an image";
    bin.extend_from_slice(image);
    bin.resize(bin.len().next_multiple_of(4), 0);
    let json = serde_json::json!({
        "asset": {"version": "2.0"},
        "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "COLOR_0": 1}, "material": 0}]}],
        "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}],
        "textures": [{"source": 0}],
        "images": [{"bufferView": 2, "mimeType": "image/png"}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "type": "VEC3", "count": 3, "min": [0, 0, 0], "max": [1, 1, 0]},
            {"bufferView": 1, "componentType": 5121, "type": "VEC4", "count": 3, "normalized": true}
        ],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 36},
            {"buffer": 0, "byteOffset": 36, "byteLength": 12},
            {"buffer": 0, "byteOffset": 48, "byteLength": image.len()}
        ],
        "buffers": [{"byteLength": bin.len()}]
    });
    let mut j = serde_json::to_vec(&json).unwrap();
    j.resize(j.len().next_multiple_of(4), b' ');
    let mut glb = Vec::new();
    glb.extend_from_slice(b"glTF");
    glb.extend_from_slice(&2u32.to_le_bytes());
    glb.extend_from_slice(&((28 + j.len() + bin.len()) as u32).to_le_bytes());
    glb.extend_from_slice(&(j.len() as u32).to_le_bytes());
    glb.extend_from_slice(b"JSON");
    glb.extend_from_slice(&j);
    glb.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    glb.extend_from_slice(b"BIN\0");
    glb.extend_from_slice(&bin);
    let src = dir.with_extension("glb");
    std::fs::write(&src, glb).unwrap();
    meshlight::ingest::import(&src, dir, &Default::default()).unwrap();
}

#[test]
fn every_truncated_or_flipped_attribute_geometry_or_scene_data_file_is_rejected_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("s");
    make_store_with_attributes_and_an_image(&d);
    {
        let s = Store::open(&d).unwrap();
        assert_eq!(s.scene().blobs.len(), 1);
        let r = s.mesh_reader(&s.generation(Some(0)).unwrap().meshes[0]).unwrap();
        assert_eq!(r.meta().attributes.len(), 1);
    }
    open_and_read_all(&d).unwrap();
    every_corruption_is_rejected(&d, &["scene-data.mls", "g0000/p000000.pack", "scene.mls"]);
}

#[test]
fn an_unknown_version_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("s");
    let s = make_store(&d);
    let rel = s.generation(Some(0)).unwrap().meshes[0].geometry.clone().unwrap();
    let loc = s.locate(&rel).unwrap();
    drop(s);
    let r = loc.range_in_file().unwrap();
    let mut b = std::fs::read(&loc.path).unwrap();
    b[r.start as usize + 8] = 9;
    b[r.end as usize - 20] = 9;
    std::fs::write(&loc.path, &b).unwrap();
    let e = open_and_read_all(&d).unwrap_err().to_string();
    let shown = loc.display_path().file_name().unwrap().to_string_lossy().into_owned();
    assert!(e.contains(&shown) && e.contains("version 9"), "{e}");
}

/// The fixture in tests/data/fixture-store-v1 was written by store version 1 (geometry without sources or
/// extra attributes, a scene without textures); this build still reads it.
#[test]
fn the_v1_fixture_still_reads() {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/fixture-store-v1");
    let s = Store::open(&fixture).unwrap();
    assert_eq!(s.manifest().store_version, 1);
    assert_eq!(s.scene(), &tiny_scene());
    let g = s.generation(Some(0)).unwrap();
    let r = s.mesh_reader(&g.meshes[1]).unwrap();
    assert!(!r.meta().has_sources && r.meta().attributes.is_empty());
    assert_eq!(r.positions().unwrap()[2], [1.0, 1.0, 1.0]);
    assert_eq!(r.triangles().unwrap(), vec![[0, 1, 2], [0, 2, 3]]);
    r.verify().unwrap();
}

/// The fixture in tests/data/fixture-store-v2 was written by store version 2 (importance files of kind 5,
/// not in the fixture); this build still reads it.
#[test]
fn the_v2_fixture_still_reads() {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/fixture-store-v2");
    let s = Store::open(&fixture).unwrap();
    assert_eq!(s.manifest().store_version, 2);
    assert_eq!(s.scene(), &tiny_scene());
    let g = s.generation(Some(0)).unwrap();
    let r = s.mesh_reader(&g.meshes[1]).unwrap();
    assert_eq!(r.positions().unwrap()[2], [1.0, 1.0, 1.0]);
    assert_eq!(r.triangles().unwrap(), vec![[0, 1, 2], [0, 2, 3]]);
    r.verify().unwrap();
}

/// An importance file of known contents, for the fixture.
fn fixture_importance() -> meshlight::importance::MeshImportance {
    meshlight::importance::MeshImportance {
        iterations: 4,
        width: 8,
        height: 6,
        max_depth: 3,
        seed: 5,
        e_mean: 2.0,
        l_mean: 0.5,
        d_mean: 1.5,
        shadow: 3.0,
        view: vec![8.0, 0.0, 2.0],
        irradiance: vec![6.0, 0.0, 1.0],
        estimates: vec![3.0, 0.0, 0.25],
        silhouette: vec![1.0, 0.0, 4.0],
        counts: vec![2, 0, 1],
        ..meshlight::importance::MeshImportance::zeroed(1, 3)
    }
}

/// [`fixture_importance`] as stores before version 6 held it: without the estimate counts `C_T`.
fn fixture_importance_without_counts() -> meshlight::importance::MeshImportance {
    meshlight::importance::MeshImportance {
        counts: Vec::new(),
        ..fixture_importance()
    }
}

/// The fixture in tests/data/fixture-store-v3 was written by store version 3 (a file per mesh, with an
/// importance file beside the store's files); this build still reads it.
#[test]
fn the_v3_fixture_still_reads() {
    let fixture = check_old_fixture(3);
    // Version 3 kept each mesh in a file of its own.
    let s = Store::open(&fixture).unwrap();
    let g = s.generation(Some(0)).unwrap();
    assert_eq!(g.meshes[1].geometry.as_deref(), Some("g0000/m000001.geom"));
    s.mesh_reader(&g.meshes[1]).unwrap().verify().unwrap();
}

/// Open the fixture of store `version` (written by that version, an importance file beside the store's
/// files) and check what every fixture since version 3 holds: the scene, mesh 1's geometry, and the
/// importance as stores before version 6 held it. Returns the fixture's folder.
fn check_old_fixture(version: u32) -> std::path::PathBuf {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("tests/data/fixture-store-v{version}"));
    let s = Store::open(&fixture).unwrap();
    assert_eq!(s.manifest().store_version, version);
    assert_eq!(s.scene(), &tiny_scene());
    let g = s.generation(Some(0)).unwrap();
    let r = s.mesh_reader(&g.meshes[1]).unwrap();
    assert_eq!(r.positions().unwrap()[2], [1.0, 1.0, 1.0]);
    assert_eq!(r.triangles().unwrap(), vec![[0, 1, 2], [0, 2, 3]]);
    let imp = meshlight::importance::read(&fixture.join("importance.imp")).unwrap();
    assert_eq!(imp, fixture_importance_without_counts());
    fixture
}

/// The fixture in tests/data/fixture-store-v4 was written by store version 4 (small meshes packed); this
/// build still reads it.
#[test]
fn the_v4_fixture_still_reads() {
    check_old_fixture(4);
}

/// A task record of known contents, for the fixture: mesh 1 of generation 0 as an attempt would list it.
fn fixture_record() -> meshlight::store::task::TaskRecord {
    meshlight::store::task::TaskRecord {
        version: meshlight::store::task::RECORD_VERSION,
        generation: 0,
        stage: "import".into(),
        parent: None,
        shard: 1,
        shards: 3,
        complete: true,
        entries: vec![meshlight::store::MeshEntry {
            mesh: 1,
            geometry: Some("g0000/w0123456789abcdef/p000000.pack#0+512".into()),
            vertex_count: 4,
            triangle_count: 2,
            file_bytes: 512,
            status: meshlight::store::MeshStatus::Ok,
            history: None,
            importance: None,
        }],
        notes: vec![(1, r#"{"exact":true,"floor":null}"#.into())],
    }
}

/// The fixture in tests/data/fixture-store-v5 was written by store version 5 (task attempts and their
/// records, a record beside the store's files); this build still reads it.
#[test]
fn the_v5_fixture_still_reads() {
    let fixture = check_old_fixture(5);
    let rec = meshlight::store::task::read_record_file(&fixture.join("record.task")).unwrap();
    assert_eq!(rec, fixture_record());
}

/// The fixture in tests/data/fixture-store-v6 was written by this format version (version 6 added the
/// estimate counts to importance files, format/importance.md; the fixture holds an importance file and a
/// task record beside the store's files). A
/// change to any byte on disk must come with a version bump, its spec in format/, and a new fixture (set
/// MESHLIGHT_WRITE_FIXTURE=1 to write it); this test fails otherwise.
#[test]
fn the_v6_fixture_reads_and_is_what_this_build_writes() {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/fixture-store-v6");
    let files = [
        "MANIFEST",
        "scene.mls",
        "g0000/p000000.pack",
        "importance.imp",
        "record.task",
    ];
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("s");
    drop(make_store(&d));
    meshlight::importance::write(&d.join("importance.imp"), &fixture_importance()).unwrap();
    meshlight::store::task::write_record_file(&d.join("record.task"), &fixture_record()).unwrap();
    if std::env::var_os("MESHLIGHT_WRITE_FIXTURE").is_some() {
        for f in files {
            let to = fixture.join(f);
            std::fs::create_dir_all(to.parent().unwrap()).unwrap();
            std::fs::copy(d.join(f), to).unwrap();
        }
    }
    for f in files {
        assert!(
            std::fs::read(d.join(f)).unwrap() == std::fs::read(fixture.join(f)).unwrap(),
            "{f} is no longer written as format version 6 wrote it"
        );
    }
    let s = Store::open(&fixture).unwrap();
    assert_eq!(s.manifest().store_version, 6);
    assert_eq!(s.scene(), &tiny_scene());
    let g = s.generation(Some(0)).unwrap();
    let r = s.mesh_reader(&g.meshes[1]).unwrap();
    assert_eq!(r.positions().unwrap()[2], [1.0, 1.0, 1.0]);
    assert_eq!(r.triangles().unwrap(), vec![[0, 1, 2], [0, 2, 3]]);
    let imp = meshlight::importance::read(&fixture.join("importance.imp")).unwrap();
    assert_eq!(imp, fixture_importance());
    let rec = meshlight::store::task::read_record_file(&fixture.join("record.task")).unwrap();
    assert_eq!(rec, fixture_record());
}
