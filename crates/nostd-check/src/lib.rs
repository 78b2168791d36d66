//! Links the physalpaca core into a `#![no_std]` static library with no
//! allocator and its own panic handler: if the core (or anything it pulls
//! in) needed `std` or `alloc`, this crate would not build or link.
//! `check.c` calls the exported function from a plain C program.
#![no_std]

use nalgebra::{Matrix4, SMatrix, SVector};
use physalpaca::OnlineEstimator;
use physalpaca::State;
use physalpaca::dynamics::{CartPole, CartPoleParams};
use physalpaca::estimator::Estimator;
use physalpaca::lsq::InverseLeastSquares;
use physalpaca::nominal::NominalModel;
use physalpaca::posterior::Posterior;

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    loop {}
}

/// Identifies a (0.3 kg, 0.9 m) pole in f32 with the shipped `adaptive`
/// model — the weights are `static` arrays compiled in, no allocator, no
/// file — writing the estimated `[m_p, l]` to `out`; returns 0, or a
/// negative code on error.
#[unsafe(no_mangle)]
pub extern "C" fn physalpaca_nostd_estimator(out: &mut [f32; 2]) -> i32 {
    write_out(estimate(), out)
}

/// Writes an `Ok` result to `out` and returns 0; returns -1 on error.
fn write_out<const K: usize>(result: Result<[f32; K], physalpaca::Error>, out: &mut [f32; K]) -> i32 {
    match result {
        Ok(p) => {
            *out = p;
            0
        }
        Err(_) => -1,
    }
}

fn estimate() -> Result<[f32; 2], physalpaca::Error> {
    let sim = CartPole::new(CartPoleParams::new(0.3f32, 0.9)?, 0.05, 4)?;
    let mut est = Estimator::<f32, _, _>::pretrained("adaptive")?;
    let mut s = State::new(0.0f32, 0.0, 2.0, 0.0);
    for k in 0..50u16 {
        let t = 0.05 * f32::from(k);
        let force = 6.0 * libm::sinf(2.3 * t) + 3.0 * libm::sinf(7.1 * t);
        let next = sim.step(&s, force)?;
        est.update(&s, force, &next)?;
        s = next;
    }
    let p = est.physical().ok_or(physalpaca::Error::InsufficientExcitation)??;
    Ok([p.pole_mass, p.pole_length])
}

/// Saves the f32 `adaptive` estimator after 25 steps into a buffer on the
/// stack (postcard, no allocator), restores it into a fresh estimator, runs
/// both 25 more steps and writes the state's length to `len`; returns 0 if
/// the two agree bit for bit, 1 if not, -1 on error.
#[unsafe(no_mangle)]
pub extern "C" fn physalpaca_nostd_state(len: &mut u32) -> i32 {
    match save_restore() {
        Ok((n, same)) => {
            *len = n as u32;
            i32::from(!same)
        }
        Err(_) => -1,
    }
}

fn save_restore() -> Result<(usize, bool), physalpaca::Error> {
    let sim = CartPole::new(CartPoleParams::new(0.3f32, 0.9)?, 0.05, 4)?;
    let mut a = Estimator::<f32, _, _>::pretrained("adaptive")?;
    let mut b = Estimator::<f32, _, _>::pretrained("adaptive")?;
    let mut buf = [0u8; 16 * 1024];
    let mut s = State::new(0.0f32, 0.0, 2.0, 0.0);
    let mut n = 0;
    let mut same = true;
    for k in 0..50u16 {
        if k == 25 {
            n = a.save_state(&mut buf)?;
            b.restore_state(&buf[..n])?;
        }
        let t = 0.05 * f32::from(k);
        let force = 6.0 * libm::sinf(2.3 * t);
        let next = sim.step(&s, force)?;
        let la = a.update(&s, force, &next)?.log_likelihood;
        if k >= 25 {
            same &= la.to_bits() == b.update(&s, force, &next)?.log_likelihood.to_bits();
        }
        s = next;
    }
    Ok((n, same))
}

/// Simulates 200 steps of a (0.3 kg, 0.9 m) pole in f32, identifies it with
/// the nominal posterior and with inverse least squares, and returns the
/// inverse-least-squares pole length (≈ 0.9), or a negative code on error.
#[unsafe(no_mangle)]
pub extern "C" fn physalpaca_nostd_check() -> f32 {
    run().unwrap_or(-1.0)
}

fn run() -> Result<f32, physalpaca::Error> {
    let sim = CartPole::new(CartPoleParams::new(0.3f32, 0.9)?, 0.05, 4)?;
    let model = NominalModel::new(1.0f32, 9.81, 1.0, 0.05)?;
    let mut post =
        Posterior::<f32, 2>::new(SVector::from([0.3, 0.3]), SMatrix::identity() * 0.01, Matrix4::identity() * 1e-4)?;
    let mut ls = InverseLeastSquares::new(1.0f32, 9.81, 0.05)?;
    let mut s = State::new(0.0f32, 0.0, 1.0, 0.0);
    for k in 0..200u16 {
        let force = 5.0 * libm::sinf(0.37 * f32::from(k));
        let next = sim.step(&s, force)?;
        let (phi, b) = model.features(&s, force)?;
        post.update(&phi, &b, &(next - s))?;
        ls.update(&s, force, &next)?;
        s = next;
    }
    Ok(ls.estimate()?.pole_length)
}

/// Identifies a (0.3 kg, 0.9 m) pole with cart friction 0.5 N·s/m and pivot
/// damping 0.02 N·m·s/rad in f32 with the friction form of inverse least
/// squares, writing `[m_p, l, b_c, b_p]` to `out`; returns 0, or a negative
/// code on error.
#[unsafe(no_mangle)]
pub extern "C" fn physalpaca_nostd_friction(out: &mut [f32; 4]) -> i32 {
    write_out(friction(), out)
}

fn friction() -> Result<[f32; 4], physalpaca::Error> {
    let sim = CartPole::new(CartPoleParams::new(0.3f32, 0.9)?.with_damping(0.5, 0.02)?, 0.05, 4)?;
    let mut ls = InverseLeastSquares::with_friction(1.0f32, 9.81, 0.05)?;
    let mut s = State::new(0.0f32, 0.0, 1.0, 0.0);
    for k in 0..200u16 {
        let force = 5.0 * libm::sinf(0.37 * f32::from(k)) + 2.0 * libm::sinf(1.3 * f32::from(k));
        let next = sim.step(&s, force)?;
        ls.update(&s, force, &next)?;
        s = next;
    }
    let (pole, friction) = (ls.estimate()?, ls.friction()?);
    Ok([pole.pole_mass, pole.pole_length, friction.cart_friction, friction.pivot_damping])
}
