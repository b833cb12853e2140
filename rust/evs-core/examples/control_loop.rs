//! Embedding the controller in a robot's control loop with only `evs-core` (no Python).
//!
//! A real robot would read its camera column and sonar echo each cycle; here a small
//! stand-in plant (a unicycle seen through the same sensor models) plays that part, so the
//! loop is runnable: `cargo run --release -p evs-core --example control_loop`.

use evs_core::sensors::{Calibration, Camera, Sonar, controller_features};
use evs_core::{Controller, Gain};
use nalgebra::{Point2, Vector2};

fn main() -> Result<(), evs_core::EvsError> {
    // What the robot knows: its law (λ = 1, K = I, goal 2 m straight ahead) and its sensors.
    let law = Controller::new(1.0, Gain::diagonal(1.0, 1.0)?, Vector2::new(0.0, 2.0))?;
    let camera = Camera {
        quantize: true,
        ..Camera::default()
    };
    let sonar = Sonar::default();
    let calibration = Calibration::default();
    camera.validate()?;
    sonar.validate()?;

    // The stand-in world: the target 6 m ahead, 3 m to the left, in the body frame.
    let mut target = Point2::new(6.0, 3.0);
    let period = 0.05; // a 20 Hz control loop
    for cycle in 0..=400 {
        // 1. Read the sensors (here: from the stand-in world).
        let (Some(pixel), Some(tof)) = (camera.read(&target, 0.0), sonar.read(&target, 0.0)) else {
            println!("cycle {cycle}: target lost");
            break;
        };
        // 2. Turn readings into features with the controller's calibration, 3. apply the law.
        let s = controller_features(
            pixel,
            tof,
            law.focal_length(),
            &camera,
            &sonar,
            &calibration,
        )
        .expect("in view");
        let u = law.step(&s)?; // allocation-free: u = J(s)⁻¹ K (s* − s)
        if cycle % 40 == 0 {
            println!(
                "t = {:5.2} s  pixel {pixel:6.0}  range {:6.3} m  u = ({:+.3} m/s, {:+.3} rad/s)",
                cycle as f64 * period,
                s[1],
                u[0],
                u[1]
            );
        }
        // 4. Send u to the wheels; the stand-in moves the target in the body frame by
        //    ṗ = J_ℓ M u = [−u₁ + u₂ y, −u₂ x] over one period (explicit Euler substeps).
        for _ in 0..10 {
            let h = period / 10.0;
            let (x, y) = (target.x, target.y);
            target = Point2::new(x + h * (-u[0] + u[1] * y), y + h * (-u[1] * x));
        }
    }
    println!(
        "final body-frame target: ({:.4}, {:.4}) m",
        target.x, target.y
    );
    Ok(())
}
