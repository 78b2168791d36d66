//! Kernel paths: which vector instructions the step's kernels run on
//! (`docs/design.md#kernel-paths`).
//!
//! The network and posterior kernels are written once, generic over an
//! instruction set ([`Isa`]), and compiled once per path:
//!
//! | path | instructions | chosen when |
//! |---|---|---|
//! | [`KernelPath::Portable`] | whatever the build targets (SSE2 on a default x86-64 build), no fused multiply-add | always available; the only path of a `no_std` build |
//! | [`KernelPath::Avx2`] | AVX2 and FMA, 256-bit vectors | `std` on x86-64, detected at run time |
//! | [`KernelPath::Avx512`] | AVX-512F and FMA, 512-bit vectors | `std` on x86-64, detected at run time |
//!
//! [`KernelPath::auto`] picks the fastest path the CPU has, once per
//! process; an estimator records the path it was built with, and
//! `set_kernel_path` forces another. The paths differ only by rounding:
//! the dispatched paths fuse `a·b + c` into one rounding and sum in wider
//! blocks. Each path is deterministic, and the portable path computes the
//! same bits on every platform.
//!
//! A `no_std` build has no run-time detection: it runs the portable
//! arithmetic, compiled for the target the build names
//! (`-C target-cpu=…` or `-C target-feature=…`), which widens its vectors
//! but never fuses a multiply-add.
//!
//! ```
//! use physalpaca::simd::KernelPath;
//! let path = KernelPath::auto();
//! assert!(path.is_supported());
//! assert!(KernelPath::Portable.is_supported());
//! assert_eq!(KernelPath::from_name(path.name()), Some(path));
//! ```
//!
//! This module is the crate's one dispatch point, and the only code that
//! is allowed `unsafe`: calling a function compiled for instructions that
//! the CPU may lack. Every such call is guarded by a detection.

// Everything on a dispatched path must be inlined into the function that
// enables the instructions (see `Kernel`).
#![allow(clippy::inline_always)]

use crate::Real;

/// A way to run the kernels; see the [module documentation](self).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum KernelPath {
    /// The portable arithmetic: no fused multiply-add, the build's target.
    Portable,
    /// AVX2 and FMA (x86-64, `std`).
    Avx2,
    /// AVX-512F and FMA (x86-64, `std`).
    Avx512,
}

impl KernelPath {
    /// Every path, portable first.
    pub const ALL: [Self; 3] = [Self::Portable, Self::Avx2, Self::Avx512];

    /// The names [`Self::from_name`] takes, for error messages.
    pub const EXPECTED: &'static str = "one of \"auto\", \"portable\", \"avx2\", \"avx512\"";

    /// The path's name: `"portable"`, `"avx2"` or `"avx512"`.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Portable => "portable",
            Self::Avx2 => "avx2",
            Self::Avx512 => "avx512",
        }
    }

    /// The path named `name` (see [`Self::name`]); `"auto"` is
    /// [`Self::auto`].
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "auto" => Some(Self::auto()),
            "portable" => Some(Self::Portable),
            "avx2" => Some(Self::Avx2),
            "avx512" => Some(Self::Avx512),
            _ => None,
        }
    }

    /// Whether this CPU (and this build) can run the path.
    pub fn is_supported(self) -> bool {
        match self {
            Self::Portable => true,
            Self::Avx2 => detect::avx2(),
            Self::Avx512 => detect::avx512(),
        }
    }

    /// The fastest path this CPU supports. Detected once (the standard
    /// library caches it); [`KernelPath::Portable`] without `std` or off
    /// x86-64.
    pub fn auto() -> Self {
        if detect::avx512() {
            Self::Avx512
        } else if detect::avx2() {
            Self::Avx2
        } else {
            Self::Portable
        }
    }

    /// The supported paths, portable first.
    pub fn supported() -> impl Iterator<Item = Self> {
        Self::ALL.into_iter().filter(|p| p.is_supported())
    }

    /// `self` if it is supported, else an error naming `argument`.
    pub fn checked(self, argument: &'static str) -> crate::Result<Self> {
        if self.is_supported() {
            Ok(self)
        } else {
            Err(crate::Error::InvalidArgument { argument, expected: "a kernel path this CPU supports" })
        }
    }
}

impl Default for KernelPath {
    /// [`KernelPath::auto`].
    fn default() -> Self {
        Self::auto()
    }
}

impl core::fmt::Display for KernelPath {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(all(feature = "std", target_arch = "x86_64"))]
mod detect {
    pub(super) fn avx2() -> bool {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    pub(super) fn avx512() -> bool {
        avx2() && std::is_x86_feature_detected!("avx512f")
    }
}

#[cfg(not(all(feature = "std", target_arch = "x86_64")))]
mod detect {
    pub(super) fn avx2() -> bool {
        false
    }
    pub(super) fn avx512() -> bool {
        false
    }
}

mod sealed {
    pub trait Sealed {}
}

/// An instruction set the kernels are compiled for: how a multiply-add
/// rounds and how wide the blocks of the loops are. An implementation
/// detail, public only because [`crate::mlp::NetStore`] names it.
#[doc(hidden)]
pub trait Isa: Copy + sealed::Sealed + 'static {
    /// Bytes of one vector register.
    const WIDTH: usize;
    /// Outputs per block of the `f64` network layers (accumulators held in
    /// registers).
    const NET_BLOCK: usize;
    /// `a·b + c`: fused (one rounding) on the dispatched paths.
    fn madd<T: Real>(a: T, b: T, c: T) -> T;
    /// Rows of the posterior kernels handled together for scalar `T`: two
    /// vector registers' worth, at most [`MAX_ROWS`].
    #[inline(always)]
    fn rows<T>() -> usize {
        let r = 2 * Self::WIDTH / size_of::<T>();
        if r > MAX_ROWS { MAX_ROWS } else { r }
    }
}

/// The largest [`Isa::rows`].
pub(crate) const MAX_ROWS: usize = 16;

/// The portable arithmetic.
#[doc(hidden)]
#[derive(Clone, Copy, Debug)]
pub struct Portable;

impl sealed::Sealed for Portable {}
impl Isa for Portable {
    const WIDTH: usize = 16;
    const NET_BLOCK: usize = 16;
    #[inline(always)]
    fn madd<T: Real>(a: T, b: T, c: T) -> T {
        a * b + c
    }
    #[inline(always)]
    fn rows<T>() -> usize {
        4
    }
}

/// AVX2 + FMA.
#[cfg(all(feature = "std", target_arch = "x86_64"))]
#[doc(hidden)]
#[derive(Clone, Copy, Debug)]
pub struct Avx2;

#[cfg(all(feature = "std", target_arch = "x86_64"))]
impl sealed::Sealed for Avx2 {}
#[cfg(all(feature = "std", target_arch = "x86_64"))]
impl Isa for Avx2 {
    const WIDTH: usize = 32;
    const NET_BLOCK: usize = 32;
    #[inline(always)]
    fn madd<T: Real>(a: T, b: T, c: T) -> T {
        a.fused_mul_add(b, c)
    }
}

/// AVX-512F + FMA.
#[cfg(all(feature = "std", target_arch = "x86_64"))]
#[doc(hidden)]
#[derive(Clone, Copy, Debug)]
pub struct Avx512;

#[cfg(all(feature = "std", target_arch = "x86_64"))]
impl sealed::Sealed for Avx512 {}
#[cfg(all(feature = "std", target_arch = "x86_64"))]
impl Isa for Avx512 {
    const WIDTH: usize = 64;
    const NET_BLOCK: usize = 64;
    #[inline(always)]
    fn madd<T: Real>(a: T, b: T, c: T) -> T {
        a.fused_mul_add(b, c)
    }
}

/// A computation generic over the instruction set, run by [`dispatch`].
/// `run` must be `#[inline(always)]`, and so must everything it calls on
/// the hot path: only code inlined into the dispatched function is
/// compiled for its instructions.
pub(crate) trait Kernel {
    /// What the computation returns.
    type Output;
    /// The computation, on instruction set `I`.
    fn run<I: Isa>(self) -> Self::Output;
}

/// Runs `kernel` on `path`. A path the CPU does not support runs the
/// portable code instead (the constructors refuse such a path, so this
/// is a guard, not a behaviour).
#[inline]
pub(crate) fn dispatch<K: Kernel>(path: KernelPath, kernel: K) -> K::Output {
    match path {
        KernelPath::Portable => kernel.run::<Portable>(),
        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        KernelPath::Avx512 if detect::avx512() => {
            // SAFETY: the CPU has AVX-512F, AVX2 and FMA (detected on the
            // line above), the only requirement of `run_avx512`.
            #[allow(unsafe_code)]
            unsafe {
                run_avx512(kernel)
            }
        }
        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        KernelPath::Avx2 if detect::avx2() => {
            // SAFETY: the CPU has AVX2 and FMA (detected on the line
            // above), the only requirement of `run_avx2`.
            #[allow(unsafe_code)]
            unsafe {
                run_avx2(kernel)
            }
        }
        _ => kernel.run::<Portable>(),
    }
}

#[cfg(all(feature = "std", target_arch = "x86_64"))]
#[target_feature(enable = "avx2,fma")]
fn run_avx2<K: Kernel>(kernel: K) -> K::Output {
    kernel.run::<Avx2>()
}

#[cfg(all(feature = "std", target_arch = "x86_64"))]
#[target_feature(enable = "avx512f,avx2,fma")]
fn run_avx512<K: Kernel>(kernel: K) -> K::Output {
    kernel.run::<Avx512>()
}
