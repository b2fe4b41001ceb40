//! [`BridgePool`]: the bridge processes of a run, lent one per episode in flight.
//!
//! A run over real scenes needs one loaded habitat-sim per episode in flight, and loading a
//! scene takes seconds, so the pool keeps bridges between episodes: an episode of a scene some
//! idle bridge already has loaded gets that bridge as is; otherwise a new bridge is started
//! while fewer than `world.habitat.pool_size` run, and else an idle bridge of another scene
//! loads this one. When none is free, [`WorldSource::acquire`] waits for one.
//!
//! A world released as unhealthy (its episode failed because of it: the bridge died, hung or
//! answered with an error), or whose process has exited, is never lent again: it is dropped,
//! which stops its process (SIGTERM, then SIGKILL after `stop_grace_s`) and removes a killed
//! bridge's iceoryx2 files, and the next acquire starts a replacement. Each bridge has its own
//! service prefix, `<prefix>/bridge<n>`.
//!
//! [`PooledScene`] is the [`WorldSource`] of one scene of the pool, what a run's episode specs
//! hold.

use crate::process::{BridgeProcess, BridgeSpawn};
use crate::world::{Connection, HabitatWorld, SceneSpec};
use scope_core::config::ScopeConfig;
use scope_core::ids::SceneId;
use scope_core::world::{World, WorldError, WorldSource};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::Duration;

/// How long an acquire waits between looks at the pool while every bridge is busy (a released
/// world whose last references the episode's actors still drop is looked at again then).
const RECHECK: Duration = Duration::from_millis(50);

/// The bridges of a run.
#[derive(Debug)]
pub struct BridgePool {
    cfg: Arc<ScopeConfig>,
    spawn: BridgeSpawn,
    capacity: usize,
    state: Mutex<PoolState>,
    freed: Condvar,
}

#[derive(Debug, Default)]
struct PoolState {
    /// Loaded worlds no episode holds, oldest release first.
    idle: Vec<Arc<HabitatWorld>>,
    /// Worlds lent to episodes.
    leased: Vec<Arc<HabitatWorld>>,
    /// Bridges running or starting (idle + leased + starting).
    live: usize,
    /// Bridges started so far (numbers the service prefixes).
    started: u64,
}

/// What an acquire does once it has looked at the pool.
enum Plan {
    Reuse(Arc<HabitatWorld>),
    Start(u64),
    Reload(Arc<HabitatWorld>),
    Wait,
}

impl BridgePool {
    /// A pool of at most `world.habitat.pool_size` bridges (at least one) started from `spawn`
    /// (whose `service_prefix` is the prefix of every bridge's own), loading scenes with the
    /// sensor and agent settings of `cfg`.
    pub fn new(cfg: Arc<ScopeConfig>, spawn: BridgeSpawn) -> Arc<Self> {
        let capacity = cfg.world.habitat.pool_size.max(1) as usize;
        Arc::new(Self {
            cfg,
            spawn,
            capacity,
            state: Mutex::new(PoolState::default()),
            freed: Condvar::new(),
        })
    }

    /// The [`WorldSource`] of `scene` in this pool.
    pub fn scene(self: &Arc<Self>, scene: SceneSpec) -> Arc<PooledScene> {
        Arc::new(PooledScene {
            scene_id: scene.scene_id(),
            pool: Arc::clone(self),
            scene,
        })
    }

    /// Bridges running or starting now.
    pub fn live(&self) -> usize {
        self.lock().live
    }

    /// Bridges started since the pool was made (replacements included).
    pub fn started(&self) -> u64 {
        self.lock().started
    }

    /// The process id of the bridge behind `world`, a world this pool lent and that is not
    /// released yet (`None` otherwise, or for a bridge this process does not own).
    pub fn bridge_pid(&self, world: &Arc<dyn World>) -> Option<u32> {
        let key = Arc::as_ptr(world).cast::<()>();
        let st = self.lock();
        st.leased
            .iter()
            .find(|w| Arc::as_ptr(w).cast::<()>() == key)
            .and_then(|w| w.bridge_pid())
    }

    fn lock(&self) -> MutexGuard<'_, PoolState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn plan(&self, st: &mut PoolState, spec: &SceneSpec) -> Plan {
        if let Some(i) = st.idle.iter().position(|w| w.scene_path() == spec.scene) {
            return Plan::Reuse(st.idle.remove(i));
        }
        if st.live < self.capacity {
            st.live += 1;
            st.started += 1;
            return Plan::Start(st.started - 1);
        }
        // Another scene's idle bridge that nothing holds any more loads this one.
        if let Some(i) = st.idle.iter().position(|w| Arc::strong_count(w) == 1) {
            return Plan::Reload(st.idle.remove(i));
        }
        Plan::Wait
    }

    fn acquire(&self, spec: &SceneSpec) -> Result<Arc<HabitatWorld>, WorldError> {
        let mut st = self.lock();
        loop {
            match self.plan(&mut st, spec) {
                Plan::Reuse(w) => {
                    tracing::debug!(scene = %spec.scene.display(), "reusing a loaded bridge");
                    st.leased.push(Arc::clone(&w));
                    return Ok(w);
                }
                Plan::Start(n) => {
                    drop(st);
                    return self.lend(self.start(n, spec));
                }
                Plan::Reload(w) => {
                    drop(st);
                    let loaded = Arc::try_unwrap(w)
                        .map_err(|_| WorldError::Bridge {
                            message: "an idle bridge was still in use".to_owned(),
                        })
                        .and_then(HabitatWorld::into_connection)
                        .and_then(|conn| HabitatWorld::load(conn, &self.cfg, spec))
                        .map(Arc::new);
                    return self.lend(loaded);
                }
                Plan::Wait => {
                    st = self
                        .freed
                        .wait_timeout(st, RECHECK)
                        .map(|(g, _)| g)
                        .unwrap_or_else(|e| e.into_inner().0);
                }
            }
        }
    }

    /// Records a world started or reloaded outside the lock as lent; a failure gives its place
    /// in the pool back (the bridge went with its connection; a new one may start).
    fn lend(
        &self,
        loaded: Result<Arc<HabitatWorld>, WorldError>,
    ) -> Result<Arc<HabitatWorld>, WorldError> {
        let mut st = self.lock();
        match loaded {
            Ok(w) => {
                st.leased.push(Arc::clone(&w));
                Ok(w)
            }
            Err(e) => {
                st.live -= 1;
                self.freed.notify_all();
                Err(e)
            }
        }
    }

    fn start(&self, n: u64, spec: &SceneSpec) -> Result<Arc<HabitatWorld>, WorldError> {
        let mut spawn = self.spawn.clone();
        spawn.service_prefix = format!("{}/bridge{n}", self.spawn.service_prefix);
        let process = BridgeProcess::start(&spawn).map_err(|e| WorldError::Bridge {
            message: format!("cannot start a habitat bridge ({}): {e}", spawn.python),
        })?;
        let world = HabitatWorld::load(Connection::Owned(Box::new(process)), &self.cfg, spec)?;
        Ok(Arc::new(world))
    }

    fn release(&self, world: Arc<dyn World>, healthy: bool) {
        let key = Arc::as_ptr(&world).cast::<()>();
        drop(world);
        let mut st = self.lock();
        let Some(i) = st
            .leased
            .iter()
            .position(|w| Arc::as_ptr(w).cast::<()>() == key)
        else {
            tracing::warn!("a world not lent by this pool was given back; ignored");
            return;
        };
        let w = st.leased.remove(i);
        if healthy && w.bridge_alive() {
            st.idle.push(w);
        } else {
            tracing::info!(
                scene = %w.scene_path().display(),
                healthy,
                "dropping a habitat bridge; the next episode starts a new one"
            );
            st.live -= 1;
            drop(st);
            // Its process stops when the episode's actors drop their last references.
            drop(w);
        }
        self.freed.notify_all();
    }
}

/// One scene of a [`BridgePool`]: the [`WorldSource`] an episode of that scene holds.
#[derive(Debug)]
pub struct PooledScene {
    scene_id: SceneId,
    pool: Arc<BridgePool>,
    scene: SceneSpec,
}

impl PooledScene {
    /// What is loaded for this scene.
    pub fn spec(&self) -> &SceneSpec {
        &self.scene
    }
}

impl WorldSource for PooledScene {
    fn scene_id(&self) -> &SceneId {
        &self.scene_id
    }

    fn acquire(&self) -> Result<Arc<dyn World>, WorldError> {
        let w: Arc<dyn World> = self.pool.acquire(&self.scene)?;
        Ok(w)
    }

    fn release(&self, world: Arc<dyn World>, healthy: bool) {
        self.pool.release(world, healthy);
    }
}
