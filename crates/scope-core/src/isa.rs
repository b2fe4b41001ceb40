//! Which instruction set a hot loop runs on. The workspace is built for the portable x86-64
//! baseline (SSE2: 4 lanes of `f32`), so a binary runs on any x86-64 machine; a few loops that
//! vectorise well (rasterizing, downscaling, resizing, counting instance ids) are also
//! compiled for AVX2 and picked here at run time. Both builds of a loop do the same arithmetic
//! lane for lane (Rust never fuses a multiply and an add on its own), so they give the same
//! bytes; each such loop has a test that runs both and compares.

use std::cell::Cell;

/// The build of a hot loop to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    /// The portable build (SSE2 on x86-64; whatever the target has elsewhere).
    Portable,
    /// The AVX2 build (x86-64 only).
    #[cfg(target_arch = "x86_64")]
    Avx2,
}

thread_local! {
    static FORCE_PORTABLE: Cell<bool> = const { Cell::new(false) };
}

impl Isa {
    /// The fastest build this CPU runs, or [`Isa::Portable`] inside [`Isa::portable_in`] on
    /// this thread. The CPU's features are detected once per process (std caches them).
    #[inline]
    pub fn detect() -> Self {
        if FORCE_PORTABLE.with(Cell::get) {
            return Self::Portable;
        }
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            return Self::Avx2;
        }
        Self::Portable
    }

    /// Runs `f` with [`Isa::detect`] answering [`Isa::Portable`] on this thread (for tests that
    /// compare the builds; a loop that fans out decides on the calling thread).
    pub fn portable_in<R>(f: impl FnOnce() -> R) -> R {
        struct Reset(bool);
        impl Drop for Reset {
            fn drop(&mut self) {
                FORCE_PORTABLE.with(|c| c.set(self.0));
            }
        }
        let _reset = Reset(FORCE_PORTABLE.with(|c| c.replace(true)));
        f()
    }
}

#[cfg(test)]
mod tests {
    use super::Isa;

    #[test]
    fn portable_in_forces_the_portable_build_and_restores() {
        let outside = Isa::detect();
        assert_eq!(Isa::portable_in(Isa::detect), Isa::Portable);
        assert_eq!(
            Isa::portable_in(|| Isa::portable_in(Isa::detect)),
            Isa::Portable
        );
        assert_eq!(Isa::detect(), outside);
    }
}
