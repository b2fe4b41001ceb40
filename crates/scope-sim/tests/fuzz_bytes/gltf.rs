//! glTF import.

use super::*;

// ---------------------------------------------------------------------------------------------
// glTF import

/// A GLB rebuilt from a JSON chunk and a BIN chunk, with correct lengths and padding.
fn glb(json: &[u8], bin: &[u8]) -> Vec<u8> {
    let pad = |b: &[u8], with: u8| {
        let mut v = b.to_vec();
        while !v.len().is_multiple_of(4) {
            v.push(with);
        }
        v
    };
    let (json, bin) = (pad(json, b' '), pad(bin, 0));
    let total = 12 + 8 + json.len() + if bin.is_empty() { 0 } else { 8 + bin.len() };
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    if !bin.is_empty() {
        out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&bin);
    }
    out
}

/// The JSON and BIN chunks of a GLB written by `to_glb_bytes`.
fn chunks(glb: &[u8]) -> (Value, Vec<u8>) {
    let u32_at = |i: usize| u32::from_le_bytes(glb[i..i + 4].try_into().unwrap()) as usize;
    let json_len = u32_at(12);
    let json = serde_json::from_slice(&glb[20..20 + json_len]).unwrap();
    let bin_at = 20 + json_len;
    let bin = if glb.len() > bin_at + 8 {
        glb[bin_at + 8..bin_at + 8 + u32_at(bin_at)].to_vec()
    } else {
        Vec::new()
    };
    (json, bin)
}

/// The importer on one byte string; an accepted file must hold usable meshes.
fn check_gltf(
    bytes: &[u8],
    origin: &str,
    tally: &Tally,
) -> Result<Option<ImportedScene>, TestCaseError> {
    let r = import_slice(bytes, None, origin);
    tally.count("import_slice", &r);
    match r {
        Ok(scene) => {
            prop_assert_eq!(scene.source.as_str(), origin);
            for m in &scene.meshes {
                prop_assert!(m.instance.0 != 0, "mesh {} without an instance", m.name);
                prop_assert!(m.vertices.iter().flatten().all(|c| c.is_finite()));
                let n = m.vertices.len();
                prop_assert!(
                    m.indices.iter().flatten().all(|&i| (i as usize) < n),
                    "mesh {} indexes past its {n} vertices",
                    m.name
                );
            }
            Ok(Some(scene))
        }
        Err(e) => {
            check_gltf_error(&e, origin)?;
            Ok(None)
        }
    }
}

/// An accepted import turns into a ray-cast world, or says which mesh it refused.
fn check_ray_world(scene: ImportedScene, origin: &str, tally: &Tally) -> TestCaseResult {
    let r = scene.into_ray_world();
    tally.count("into_ray_world", &r);
    if let Err(e) = &r {
        check_gltf_error(e, origin)?;
    }
    Ok(())
}

/// A small house keeps each case quick (the importer reads every mesh of it).
fn small_house_glb() -> Vec<u8> {
    let mut scene = house();
    let keep: Vec<_> = scene.objects.iter().take(6).map(|o| o.instance).collect();
    scene.objects.retain(|o| keep.contains(&o.instance));
    scene.objects.iter_mut().for_each(|o| {
        if o.support.is_some_and(|s| !keep.contains(&s)) {
            o.support = None;
        }
    });
    scene.structure.truncate(8);
    scene.validate("<small house>").unwrap();
    to_glb_bytes(&scene).unwrap()
}

#[test]
fn gltf_import_takes_noise() {
    fuzz(
        "glTF/noise",
        10000,
        (
            proptest::collection::vec(any::<u8>(), 0..2048),
            prop_oneof![Just(None), Just(Some(b"glTF")), Just(Some(b"{\"as"))],
        ),
        |(noise, prefix), tally| {
            let mut bytes = Vec::new();
            if let Some(p) = prefix {
                bytes.extend_from_slice(p);
                if p == b"glTF" {
                    bytes.extend_from_slice(&2u32.to_le_bytes());
                    bytes.extend_from_slice(&((noise.len() + 12) as u32).to_le_bytes());
                }
            }
            bytes.extend_from_slice(&noise);
            if let Some(scene) = check_gltf(&bytes, "noise.glb", tally)? {
                check_ray_world(scene, "noise.glb", tally)?;
            }
            Ok(())
        },
    );
}

#[test]
fn gltf_import_takes_edited_houses() {
    let base = small_house_glb();
    eprintln!("glTF base: {} bytes", base.len());
    fuzz(
        "glTF/byte edits of a house",
        10000,
        proptest::collection::vec(byte_edit(), 1..4),
        |edits, tally| {
            let mut bytes = base.clone();
            for e in &edits {
                edit_bytes(&mut bytes, e);
            }
            if let Some(scene) = check_gltf(&bytes, "house.glb", tally)? {
                check_ray_world(scene, "house.glb", tally)?;
            }
            Ok(())
        },
    );
}

#[test]
fn gltf_import_takes_houses_with_edited_json_chunks() {
    let (json, bin) = chunks(&small_house_glb());
    fuzz(
        "glTF/edited JSON chunk",
        5000,
        (proptest::collection::vec(json_edit(), 1..4), any::<bool>()),
        |(edits, as_glb), tally| {
            let mut doc = json.clone();
            for e in &edits {
                edit_json(&mut doc, e);
            }
            let text = doc.to_string();
            // As a GLB around the original BIN chunk, or as a `.gltf` text with no buffers.
            let bytes = if as_glb {
                glb(text.as_bytes(), &bin)
            } else {
                text.into_bytes()
            };
            if let Some(scene) = check_gltf(&bytes, "edited.glb", tally)? {
                check_ray_world(scene, "edited.glb", tally)?;
            }
            Ok(())
        },
    );
}

/// Regression: a GLB whose header declares a total length under 12 bytes panicked inside the
/// `gltf` reader ("attempt to subtract with overflow", debug builds); it is now an `Invalid`
/// error naming the origin and the header length.
#[test]
fn regression_a_glb_length_shorter_than_its_header_panicked() {
    let mut bytes = small_house_glb();
    for length in [0u32, 1, 11] {
        bytes[8..12].copy_from_slice(&length.to_le_bytes());
        let e = import_slice(&bytes, None, "short.glb").unwrap_err();
        let shown = e.to_string();
        assert!(
            matches!(&e, GltfError::Invalid { field, .. } if field == "GLB header length"),
            "{shown}"
        );
        assert!(
            shown.starts_with("short.glb: GLB header length: "),
            "{shown}"
        );
        assert!(
            shown.contains(&format!("declares {length} bytes")),
            "{shown}"
        );
    }
    // Twelve and more go to the reader (which takes the chunks as they are): no panic.
    bytes[8..12].copy_from_slice(&12u32.to_le_bytes());
    if let Err(e) = import_slice(&bytes, None, "short.glb") {
        assert!(e.to_string().starts_with("short.glb: "), "{e}");
    }
}

/// Regression: a primitive whose `POSITION` names a missing accessor panicked inside the `gltf`
/// validator ("index out of bounds"); it is now an `Invalid` error naming the attribute.
#[test]
fn regression_a_position_accessor_index_out_of_range_panicked() {
    let (json, bin) = chunks(&small_house_glb());
    let n = json["accessors"].as_array().unwrap().len();
    for (doc, text) in [
        (
            {
                let mut d = json.clone();
                d["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = Value::from(n);
                d
            },
            "as GLB",
        ),
        (
            {
                let mut d = json.clone();
                d["accessors"] = Value::Array(Vec::new());
                d
            },
            "without accessors",
        ),
    ] {
        let bytes = glb(doc.to_string().as_bytes(), &bin);
        let e = import_slice(&bytes, None, "positions.glb").unwrap_err();
        let shown = e.to_string();
        assert!(
            matches!(&e, GltfError::Invalid { field, .. }
                if field == "meshes[0].primitives[0].attributes.POSITION"),
            "{text}: {shown}"
        );
        assert!(
            shown.starts_with(
                "positions.glb: meshes[0].primitives[0].attributes.POSITION: accessor "
            ),
            "{shown}"
        );
    }
}

/// The file path version: bytes on disk, errors naming the path.
#[test]
fn gltf_files_name_their_path() {
    let dir = scratch("gltf-files");
    let path = dir.join("house.glb");
    let base = small_house_glb();
    let origin = path.display().to_string();
    fuzz(
        "glTF/files",
        3000,
        proptest::collection::vec(byte_edit(), 0..3),
        |edits, tally| {
            let mut bytes = base.clone();
            for e in &edits {
                edit_bytes(&mut bytes, e);
            }
            write_fresh(&path, &bytes);
            let r = import_glb(&path);
            tally.count("import_glb", &r);
            if let Err(e) = &r {
                check_gltf_error(e, &origin)?;
            }
            Ok(())
        },
    );
    let missing = dir.join("missing.glb");
    let e = import_glb(&missing).unwrap_err();
    assert!(
        e.to_string().contains(&missing.display().to_string()),
        "{e}"
    );
}
