//! `Display` for the pole estimates ([`PhysicalEstimate`], [`PoleParams`]).
//!
//! Kept out of `physical.rs` so that the read-out's file holds the math and
//! its tests only.

use crate::Real;
use crate::physical::{PhysicalEstimate, PoleParams};

/// `m_p = 0.300 kg [0.280, 0.320], l = 0.900 m [0.867, 0.933]`: the median
/// and the 90% interval of each (the read-out a controller uses; for one
/// Gaussian or Student-t belief the median is the mean). The precision, 3
/// by default, applies to every number; the alternate form `{:#}` prints
/// the mean ± one moment-matched standard deviation instead.
///
/// ```
/// use physalpaca::physical::PhysicalEstimate;
/// let e = PhysicalEstimate {
///     pole_mass: 0.31, pole_length: 0.9, pole_mass_std: 0.0123, pole_length_std: 0.02,
///     pole_mass_interval: (0.28, 0.32), pole_length_interval: (0.867, 0.933),
///     pole_mass_median: 0.3, pole_length_median: 0.9,
/// };
/// assert_eq!(e.to_string(), "m_p = 0.300 kg [0.280, 0.320], l = 0.900 m [0.867, 0.933]");
/// assert_eq!(format!("{e:.1}"), "m_p = 0.3 kg [0.3, 0.3], l = 0.9 m [0.9, 0.9]");
/// assert_eq!(format!("{e:#}"), "m_p = 0.310 ± 0.012 kg, l = 0.900 ± 0.020 m");
/// ```
impl<T: Real> core::fmt::Display for PhysicalEstimate<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let p = f.precision().unwrap_or(3);
        if f.alternate() {
            return write!(
                f,
                "m_p = {:.p$} ± {:.p$} kg, l = {:.p$} ± {:.p$} m",
                self.pole_mass.widen(),
                self.pole_mass_std.widen(),
                self.pole_length.widen(),
                self.pole_length_std.widen(),
            );
        }
        let (m, l) = (self.pole_mass_interval, self.pole_length_interval);
        write!(
            f,
            "m_p = {:.p$} kg [{:.p$}, {:.p$}], l = {:.p$} m [{:.p$}, {:.p$}]",
            self.pole_mass_median.widen(),
            m.0.widen(),
            m.1.widen(),
            self.pole_length_median.widen(),
            l.0.widen(),
            l.1.widen(),
        )
    }
}

/// `m_p = 0.300 kg, l = 0.900 m` (precision 3 by default).
///
/// ```
/// use physalpaca::physical::PoleParams;
/// assert_eq!(PoleParams { pole_mass: 0.3f32, pole_length: 0.9 }.to_string(), "m_p = 0.300 kg, l = 0.900 m");
/// ```
impl<T: Real> core::fmt::Display for PoleParams<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let p = f.precision().unwrap_or(3);
        write!(f, "m_p = {:.p$} kg, l = {:.p$} m", self.pole_mass.widen(), self.pole_length.widen())
    }
}
