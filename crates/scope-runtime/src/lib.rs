//! The SCOPE runtime: the per-episode actor graph (actix) over iceoryx2 zero-copy transport, and
//! the multi-episode scheduler.
//!
//! - [`transport`]: iceoryx2 `ipc_threadsafe` publish-subscribe channels for frames, grids and
//!   images, with `repr(C)` headers, explicit sizing and an `AsyncFd` bridge into tokio.
#![warn(missing_docs)]

pub mod transport;
