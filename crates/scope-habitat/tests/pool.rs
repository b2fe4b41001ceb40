//! `BridgePool` over real bridge processes on the stand-in `habitat_sim`: a scene's bridge is
//! reused across episodes, a failed bridge is replaced, a full pool makes an episode wait, and
//! an idle bridge of another scene loads the next one. The interpreter comes from
//! `SCOPE_BRIDGE_PYTHON`.

#![allow(clippy::unwrap_used)] // a test fails loudly on a broken setup

mod common;

use common::TestEnv;
use scope_core::config::ScopeConfig;
use scope_core::frame::Point3;
use scope_core::world::{World, WorldError, WorldSource};
use scope_habitat::{BridgePool, SceneSpec, SemanticMode};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

fn cfg(pool_size: u32) -> Arc<ScopeConfig> {
    let mut cfg = ScopeConfig::default();
    cfg.agent.image_width = 33;
    cfg.agent.image_height = 25;
    cfg.agent.hfov_deg = 90.0;
    cfg.agent.camera_tilt_deg = 0.0;
    cfg.world.habitat.pool_size = pool_size;
    Arc::new(cfg)
}

fn spec(scene: PathBuf) -> SceneSpec {
    let mut s = SceneSpec::new(scene);
    s.semantic = SemanticMode::On;
    s
}

/// A second copy of the test room in another folder: another scene to the pool.
fn copy_of(scene: &Path, env: &TestEnv) -> PathBuf {
    let from = scene.parent().unwrap();
    let to = env.dir.path().join("scenes-copy");
    std::fs::create_dir_all(&to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
    to.join(scene.file_name().unwrap())
}

/// The bridge pid behind a world lent by `pool`.
fn pid(pool: &BridgePool, w: &Arc<dyn World>) -> u32 {
    pool.bridge_pid(w).unwrap()
}

fn a() -> Point3 {
    Point3::new(1.0, 0.0, 3.0)
}
fn b() -> Point3 {
    Point3::new(1.0, 0.0, 1.8)
}

#[test]
fn a_scene_keeps_its_bridge_and_a_failed_bridge_is_replaced() {
    let env = TestEnv::new("pool-reuse");
    let pool = BridgePool::new(cfg(1), env.spawn(0));
    let scene = pool.scene(spec(env.scene()));
    let w = scene.acquire().unwrap();
    let first = pid(&pool, &w);
    assert!((w.geodesic_distance(&a(), &[b()]).unwrap() - 1.2).abs() < 1e-4);
    scene.release(w, true);
    // The next episode of the scene gets the loaded bridge: no new process.
    let w = scene.acquire().unwrap();
    assert_eq!(pid(&pool, &w), first);
    assert_eq!(pool.started(), 1);
    // Its bridge dies mid-episode: the call fails, the episode releases it as unhealthy.
    common::signal(first, libc::SIGKILL);
    let err = w.geodesic_distance(&a(), &[b()]).unwrap_err();
    assert!(matches!(err, WorldError::Bridge { .. }), "{err:?}");
    scene.release(w, false);
    assert_eq!(pool.live(), 0);
    let w = scene.acquire().unwrap();
    assert_ne!(pid(&pool, &w), first, "a new bridge replaces the dead one");
    assert_eq!(pool.started(), 2);
    assert!((w.geodesic_distance(&a(), &[b()]).unwrap() - 1.2).abs() < 1e-4);
    scene.release(w, true);
    drop(scene);
    drop(pool);
    assert_eq!(env.wait_clean(), Vec::<PathBuf>::new());
}

#[test]
fn a_dead_bridge_released_as_healthy_is_not_lent_again() {
    let env = TestEnv::new("pool-dead");
    let pool = BridgePool::new(cfg(1), env.spawn(0));
    let scene = pool.scene(spec(env.scene()));
    let w = scene.acquire().unwrap();
    let first = pid(&pool, &w);
    common::signal(first, libc::SIGKILL);
    // Give the kernel a moment to make the exit visible to waitpid.
    std::thread::sleep(Duration::from_millis(200));
    scene.release(w, true);
    let w = scene.acquire().unwrap();
    assert_ne!(pid(&pool, &w), first);
    scene.release(w, true);
}

#[test]
fn a_full_pool_waits_and_an_idle_bridge_loads_the_other_scene() {
    let env = TestEnv::new("pool-wait");
    let pool = BridgePool::new(cfg(1), env.spawn(0));
    let room = env.scene();
    let one = pool.scene(spec(room.clone()));
    let two = pool.scene(spec(copy_of(&room, &env)));
    let w = one.acquire().unwrap();
    let first = pid(&pool, &w);
    let waiter = {
        let (two, pool) = (two.clone(), pool.clone());
        std::thread::spawn(move || {
            let w = two.acquire().unwrap();
            let p = pid(&pool, &w);
            let d = w.geodesic_distance(&a(), &[b()]).unwrap();
            two.release(w, true);
            (p, d)
        })
    };
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        !waiter.is_finished(),
        "one bridge, lent: the other scene waits"
    );
    one.release(w, true);
    let (p, d) = waiter.join().unwrap();
    assert_eq!(p, first, "the idle bridge loaded the other scene");
    assert!((d - 1.2).abs() < 1e-4);
    assert_eq!(pool.started(), 1);
}
