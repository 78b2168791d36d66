//! `Display` for the pole estimates ([`PhysicalEstimate`], [`PoleParams`]).
//!
//! Kept out of `physical.rs` so that the read-out's file holds the math and
//! its tests only.

use crate::Real;
use crate::physical::{PhysicalEstimate, PoleParams};

/// `m_p = 0.300 ± 0.012 kg, l = 0.900 ± 0.020 m` (± one standard
/// deviation; the precision, 3 by default, applies to every number).
///
/// ```
/// use physalpaca::physical::PhysicalEstimate;
/// let e = PhysicalEstimate {
///     pole_mass: 0.3, pole_length: 0.9, pole_mass_std: 0.0123, pole_length_std: 0.02,
///     pole_mass_interval: (0.28, 0.32), pole_length_interval: (0.867, 0.933),
///     pole_mass_median: 0.3, pole_length_median: 0.9,
/// };
/// assert_eq!(e.to_string(), "m_p = 0.300 ± 0.012 kg, l = 0.900 ± 0.020 m");
/// assert_eq!(format!("{e:.1}"), "m_p = 0.3 ± 0.0 kg, l = 0.9 ± 0.0 m");
/// ```
impl<T: Real> core::fmt::Display for PhysicalEstimate<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let p = f.precision().unwrap_or(3);
        write!(
            f,
            "m_p = {:.p$} ± {:.p$} kg, l = {:.p$} ± {:.p$} m",
            self.pole_mass.widen(),
            self.pole_mass_std.widen(),
            self.pole_length.widen(),
            self.pole_length_std.widen(),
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
