//! Failure containment: CPU work off the actor threads with panics caught, typed actor errors,
//! and the fault injection that supervision tests use.
//!
//! Every piece of work an actor does for an episode either returns a value or an
//! [`ActorError`]; a panic inside it becomes [`ActorError::Panicked`] naming the actor, so it
//! fails that episode only and never takes down an arbiter thread that other episodes' actors
//! share.

use scope_core::config::RuntimeFaultConfig;
use std::any::Any;

/// Why an actor could not do what it was asked.
#[derive(Debug, Clone, thiserror::Error)]
pub enum ActorError {
    /// The iceoryx2 transport failed.
    #[error("{actor}: transport: {message}")]
    Transport {
        /// The actor.
        actor: &'static str,
        /// What failed.
        message: String,
    },
    /// The world refused (render, move, geodesic).
    #[error("{actor}: world: {message}")]
    World {
        /// The actor.
        actor: &'static str,
        /// What failed.
        message: String,
    },
    /// Mapping or perception failed.
    #[error("{actor}: map: {message}")]
    Map {
        /// The actor.
        actor: &'static str,
        /// What failed.
        message: String,
    },
    /// The actor panicked.
    #[error("actor {actor} panicked: {message}")]
    Panicked {
        /// The actor.
        actor: &'static str,
        /// The panic message.
        message: String,
    },
    /// The actor is gone (its mailbox closed).
    #[error("actor {actor} is gone: {message}")]
    Gone {
        /// The actor.
        actor: &'static str,
        /// The mailbox error.
        message: String,
    },
    /// The agent could not build a request.
    #[error("agent: {0}")]
    Agent(String),
    /// Nothing arrived for too long.
    #[error("waited {seconds} s for {what}")]
    Timeout {
        /// What was awaited.
        what: String,
        /// For how long.
        seconds: f64,
    },
}

/// The message of a caught panic.
pub fn panic_message(p: &(dyn Any + Send)) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        (*s).to_owned()
    } else if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else {
        "non-string panic payload".to_owned()
    }
}

/// Runs CPU work on tokio's blocking pool (never on an actor thread); a panic becomes
/// [`ActorError::Panicked`] naming `actor`.
///
/// # Errors
/// What `f` returns, or [`ActorError::Panicked`].
pub async fn blocking<T, F>(actor: &'static str, f: F) -> Result<T, ActorError>
where
    T: Send + 'static,
    F: FnOnce() -> Result<T, ActorError> + Send + 'static,
{
    match tokio::task::spawn_blocking(f).await {
        Ok(r) => r,
        Err(e) if e.is_panic() => Err(ActorError::Panicked {
            actor,
            message: panic_message(&*e.into_panic()),
        }),
        Err(e) => Err(ActorError::Gone {
            actor,
            message: e.to_string(),
        }),
    }
}

/// Runs `f` with panics caught (for short synchronous work inside a handler).
///
/// # Errors
/// [`ActorError::Panicked`] naming `actor`.
pub fn guarded<T>(actor: &'static str, f: impl FnOnce() -> T) -> Result<T, ActorError> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).map_err(|p| ActorError::Panicked {
        actor,
        message: panic_message(&*p),
    })
}

/// Maps a closed mailbox of `actor` to [`ActorError::Gone`] (for `send(..).await.map_err`).
pub fn gone(actor: &'static str) -> impl FnOnce(actix::MailboxError) -> ActorError {
    move |e| ActorError::Gone {
        actor,
        message: e.to_string(),
    }
}

/// The injected fault of one episode (see `runtime.fault`).
#[derive(Clone, Debug, Default)]
pub struct FaultPlan {
    target: Option<(String, u32)>,
}

impl FaultPlan {
    /// The plan for episode `index` of the run.
    pub fn for_episode(cfg: &RuntimeFaultConfig, index: u32) -> Self {
        let hit = cfg.panic_episode >= 0 && cfg.panic_episode == i64::from(index);
        Self {
            target: hit.then(|| (cfg.panic_actor.clone(), cfg.panic_step)),
        }
    }

    /// Panics when `actor` at `step` is the injected fault (call inside guarded work).
    pub fn check(&self, actor: &str, step: u32) {
        if let Some((a, s)) = &self.target
            && a == actor
            && *s == step
        {
            panic!("injected fault: {actor} at step {step} (runtime.fault)");
        }
    }
}
