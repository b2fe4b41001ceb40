//! The Khronos glTF validator on exported houses. It needs `node` and the npm package
//! `gltf-validator`: the test command (`bash .ci/run`) installs both and names the package's
//! directory in `SCOPE_GLTF_VALIDATOR_DIR`; without that variable the test installs the package
//! itself with npm. It never skips: no `node` is a failure naming the package.

use super::export_glb;
use super::tests::small_scene;

/// Fails the test, naming the Debian package, when `node` does not run here.
fn require_node() {
    let ok = std::process::Command::new("node")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        ok,
        "the Khronos glTF validator test needs node (Debian package `nodejs`, with `npm`); \
         `bash .ci/run` installs it"
    );
}

/// The directory holding `node_modules/gltf-validator`: `SCOPE_GLTF_VALIDATOR_DIR` when set,
/// else one installed once per machine (into the system temp directory) and reused.
fn validator_dir() -> std::path::PathBuf {
    if let Some(d) = std::env::var_os("SCOPE_GLTF_VALIDATOR_DIR") {
        let d = std::path::PathBuf::from(d);
        assert!(
            d.join("node_modules/gltf-validator/package.json").is_file(),
            "SCOPE_GLTF_VALIDATOR_DIR={}: no node_modules/gltf-validator in it",
            d.display()
        );
        return d;
    }
    let dir = std::env::temp_dir().join("scope-gltf-validator-2.0.0-dev.3.10");
    if dir
        .join("node_modules/gltf-validator/package.json")
        .exists()
    {
        return dir;
    }
    // Install into a fresh directory, then move it in place, so parallel runs never see half an
    // installation.
    let staging = tempfile::tempdir().unwrap();
    let status = std::process::Command::new("npm")
        .args([
            "install",
            "--no-audit",
            "--no-fund",
            "--silent",
            "gltf-validator@2.0.0-dev.3.10",
        ])
        .current_dir(staging.path())
        .status()
        .expect("node is installed but npm cannot be run");
    assert!(status.success(), "npm install gltf-validator failed");
    let staged = staging.keep();
    if std::fs::rename(&staged, &dir).is_err() {
        // Another run won the race; theirs is complete.
        let _ = std::fs::remove_dir_all(&staged);
    }
    dir
}

#[test]
fn khronos_validator_accepts_an_exported_house() {
    require_node();
    let dir = validator_dir();
    let out = tempfile::tempdir().unwrap();
    let file = out.path().join("house.glb");
    let scene = crate::scene::generate::generate(
        3,
        &scope_core::config::SceneConfig::default(),
        &scope_core::config::AgentConfig::default(),
    )
    .unwrap();
    export_glb(&scene, &file).unwrap();
    // The hand-built room too: it has cylinders for sure.
    let small = out.path().join("small.glb");
    export_glb(&small_scene(), &small).unwrap();
    // The semantic mesh of the HM3D export (vertex colours, no materials).
    let semantic = out.path().join("house.semantic.glb");
    let bytes = super::to_semantic_glb_bytes(&scene, &crate::hm3d_export::semantic_color).unwrap();
    std::fs::write(&semantic, bytes).unwrap();
    let script = r#"
        const v = require('gltf-validator');
        const fs = require('fs');
        (async () => {
            let bad = 0;
            for (const f of process.argv.slice(1)) {
                const r = await v.validateBytes(new Uint8Array(fs.readFileSync(f)));
                const i = r.issues;
                console.log(JSON.stringify({file: f, errors: i.numErrors, warnings: i.numWarnings,
                    infos: i.numInfos, hints: i.numHints, messages: i.messages.slice(0, 20)}));
                bad += i.numErrors + i.numWarnings;
            }
            process.exit(bad > 0 ? 1 : 0);
        })().catch(e => { console.error(e); process.exit(2); });
    "#;
    let output = std::process::Command::new("node")
        .arg("-e")
        .arg(script)
        .arg(&file)
        .arg(&small)
        .arg(&semantic)
        .env("NODE_PATH", dir.join("node_modules"))
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "validator: {report}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    eprintln!("{report}");
}
