//! Tests of the layered configuration: layer order, error messages naming the key and the
//! layer, validation, the shipped `config/default.toml`, and the TOML round trip.

use super::*;
use std::io::Write;

fn tmp_toml(text: &str) -> tempfile_lite::TempFile {
    let f = tempfile_lite::TempFile::new("cfg.toml");
    std::fs::File::create(&f.path)
        .unwrap()
        .write_all(text.as_bytes())
        .unwrap();
    f
}

/// A tiny temp-file helper so scope-core needs no extra dev-dependency.
mod tempfile_lite {
    use std::path::PathBuf;
    pub struct TempFile {
        pub path: PathBuf,
    }
    impl TempFile {
        pub fn new(name: &str) -> Self {
            static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
            let id = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let path = std::env::temp_dir().join(format!(
                "scope-core-{}-{}-{id}-{name}",
                std::process::id(),
                std::thread::current()
                    .name()
                    .unwrap_or("t")
                    .replace("::", "-"),
            ));
            Self { path }
        }
    }
    impl Drop for TempFile {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

#[test]
fn defaults_validate() {
    ScopeConfig::default().validate().unwrap();
    assert_eq!(
        ScopeConfig::load(None, &[]).unwrap(),
        ScopeConfig::default()
    );
}

#[test]
fn layers_override_in_order() {
    let f = tmp_toml("[agent]\nhfov_deg = 90.0\nimage_width = 640\n");
    let cfg = ScopeConfig::load(
        Some(&f.path),
        &["agent.hfov_deg=100".into(), "scene.min_rooms=5".into()],
    )
    .unwrap();
    assert_eq!(cfg.agent.hfov_deg, 100.0);
    assert_eq!(cfg.agent.image_width, 640);
    assert_eq!(cfg.agent.image_height, 1280);
    assert_eq!(cfg.scene.min_rooms, 5);
}

#[test]
fn unknown_key_in_file_is_named() {
    let f = tmp_toml("[agent]\nhfov = 90.0\n");
    let err = ScopeConfig::load(Some(&f.path), &[])
        .unwrap_err()
        .to_string();
    assert!(err.contains("agent.hfov"), "{err}");
    assert!(err.contains(&f.path.display().to_string()), "{err}");
}

#[test]
fn unknown_section_and_override_key_are_named() {
    let err = ScopeConfig::load(None, &["agnet.radius_m=0.2".into()])
        .unwrap_err()
        .to_string();
    assert!(err.contains("agnet"), "{err}");
    assert!(err.contains("--set agnet.radius_m=0.2"), "{err}");
    let err = ScopeConfig::load(None, &["agent.radius=0.2".into()])
        .unwrap_err()
        .to_string();
    assert!(err.contains("agent.radius"), "{err}");
}

#[test]
fn wrong_type_and_bad_value_are_named() {
    let err = ScopeConfig::load(None, &["agent.image_width=wide".into()])
        .unwrap_err()
        .to_string();
    assert!(err.contains("agent.image_width"), "{err}");
    let err = ScopeConfig::load(None, &["agent.hfov_deg=200".into()])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("agent.hfov_deg") && err.contains("200"),
        "{err}"
    );
    let err = ScopeConfig::load(None, &["scene.max_rooms=2".into()])
        .unwrap_err()
        .to_string();
    assert!(err.contains("scene.max_rooms"), "{err}");
    assert!(matches!(
        ScopeConfig::load(None, &["noequals".into()]),
        Err(ConfigError::BadOverride { .. })
    ));
}

#[test]
fn syntax_error_names_the_file() {
    let f = tmp_toml("[agent\n");
    let err = ScopeConfig::load(Some(&f.path), &[]).unwrap_err();
    assert!(matches!(err, ConfigError::Syntax { .. }));
    assert!(err.to_string().contains(&f.path.display().to_string()));
}

#[test]
fn shipped_default_toml_matches_builtin_defaults() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    let cfg = ScopeConfig::load(Some(&path), &[]).unwrap();
    assert_eq!(
        cfg,
        ScopeConfig::default(),
        "config/default.toml drifted from the defaults"
    );
}

#[test]
fn bad_telemetry_values_are_named() {
    for set in [
        "telemetry.otlp_shutdown_timeout_ms=-3",
        "telemetry.otlp_shutdown_timeout_ms=0",
        "telemetry.latency_buckets_s=[1.0, 0.5]",
        "telemetry.otlp_endpoint=\"127.0.0.1:4318\"",
    ] {
        let err = ScopeConfig::load(None, &[set.into()])
            .unwrap_err()
            .to_string();
        let key = set.split('=').next().unwrap();
        assert!(err.contains(key), "{set}: {err}");
    }
}

#[test]
fn bad_snapshot_values_are_named() {
    for set in [
        "map.snapshot.min_detections=0",
        "map.snapshot.touched_radius_m=-1.0",
        "map.snapshot.touched_radius_m=nan",
        "map.snapshot.frame_confidence=\"best\"",
    ] {
        let err = ScopeConfig::load(None, &[set.into()])
            .unwrap_err()
            .to_string();
        let key = set.split('=').next().unwrap();
        let field = key.rsplit('.').next().unwrap();
        assert!(err.contains(field), "{set}: {err}");
    }
    let cfg = ScopeConfig::load(
        None,
        &[
            "map.snapshot.frame_confidence=\"group\"".into(),
            "map.snapshot.min_detections=2".into(),
            "map.snapshot.recluster_touched=true".into(),
        ],
    )
    .unwrap();
    let s = &cfg.map.snapshot;
    assert_eq!(s.frame_confidence, FrameConfidence::Group);
    assert_eq!((s.min_detections, s.recluster_touched), (2, true));
}

/// Issue 14: the pruning, frame-preference and distance switches are checked and named.
#[test]
fn bad_cleanup_and_distance_values_are_named() {
    for set in [
        "map.detection.cleanup_distance_m=-0.5",
        "map.detection.cleanup_distance_m=inf",
        "map.detection.cleanup_min_detections=0",
        "map.detection.cleanup_every_frames=-1",
        "map.detection.cleanup_min_points=\"many\"",
        "map.detection.distance_from=\"floor\"",
        "map.snapshot.prefer_kept_frames=2",
    ] {
        let err = ScopeConfig::load(None, &[set.into()])
            .unwrap_err()
            .to_string();
        let key = set.split('=').next().unwrap();
        let field = key.rsplit('.').next().unwrap();
        assert!(err.contains(field), "{set}: {err}");
    }
    let cfg = ScopeConfig::load(
        None,
        &[
            "map.detection.cleanup_every_frames=12".into(),
            "map.detection.distance_from=\"agent-xz\"".into(),
            "map.snapshot.prefer_kept_frames=false".into(),
        ],
    )
    .unwrap();
    let d = &cfg.map.detection;
    assert_eq!(d.cleanup_every_frames, 12);
    assert_eq!(d.distance_from, DistanceFrom::AgentXz);
    assert!(!cfg.map.snapshot.prefer_kept_frames);
    let alias =
        ScopeConfig::load(None, &["map.detection.distance_from=\"agent_xz\"".into()]).unwrap();
    assert_eq!(alias.map.detection.distance_from, DistanceFrom::AgentXz);
    let d = DetectionConfig::default();
    assert_eq!(
        (
            d.cleanup_every_frames,
            d.distance_from,
            SnapshotConfig::default().prefer_kept_frames
        ),
        (0, DistanceFrom::Camera, true),
        "the defaults keep the earlier behaviour"
    );
}

#[test]
fn bad_habitat_values_are_named() {
    for set in [
        "world.habitat.python=\"\"",
        "world.habitat.request_timeout_s=0",
        "world.habitat.start_timeout_s=1e20",
        "world.habitat.pool_size=0",
        "world.habitat.stop_grace_s=-1",
        "world.habitat.agent_radius_m=0",
        "world.habitat.agent_height_m=-1.5",
    ] {
        let err = ScopeConfig::load(None, &[set.into()])
            .unwrap_err()
            .to_string();
        let key = set.split('=').next().unwrap();
        assert!(err.contains(key), "{set}: {err}");
    }
    let cfg = ScopeConfig::load(
        None,
        &["world.habitat.python=\"/opt/venv/bin/python\"".into()],
    )
    .unwrap();
    assert_eq!(cfg.world.habitat.python, "/opt/venv/bin/python");
}

#[test]
fn to_toml_round_trips() {
    let cfg = ScopeConfig::default();
    let text = cfg.to_toml().unwrap();
    let back: ScopeConfig = toml::from_str(&text).unwrap();
    assert_eq!(back, cfg);
}

/// Time settings past `MAX_SECONDS` (a `Duration` conversion would panic far beyond it) and
/// unknown keys (once named `agent.nope.nope`) are errors that name the key once.
#[test]
fn huge_times_and_unknown_keys_are_named() {
    for key in [
        "vlm.openai.request_timeout_s",
        "vlm.gateway.call_deadline_s",
        "vlm.gateway.breaker_open_s",
        "vlm.surrogate.faults.hang_s",
        "daemon.drain_timeout_s",
        "runtime.event_timeout_s",
    ] {
        let e = ScopeConfig::load(None, &[format!("{key}=1e20")])
            .unwrap_err()
            .to_string();
        assert!(e.contains(key) && e.contains("seconds"), "{key}: {e}");
    }
    let e = ScopeConfig::load(None, &["agent.nope=1".into()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("key `agent.nope`"), "{e}");
}
