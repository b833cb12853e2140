//! The lane kernel of the real loop against the scalar loop (the same runs to round-off, the
//! same statuses and sample counts) over realisms that stop runs every way, and its rows the
//! same bits whatever the instruction set, pack width, chunking and threads.

use super::super::lanes;
use super::*;
use crate::batch::available_isas;
use crate::stack::simulate::StackOutcome;

/// Every number of an outcome as bits (NaN payloads included).
fn bits(o: &StackOutcome) -> Vec<u64> {
    let mut v = vec![
        o.status as u64,
        o.samples as u64,
        o.convergence_time.to_bits(),
        o.path_length.to_bits(),
        o.min_range.to_bits(),
        o.max_condition.to_bits(),
    ];
    for x in [
        &o.final_pose,
        &o.final_features,
        &o.final_error,
        &o.peak_input,
    ] {
        v.extend(x.iter().map(|x| x.to_bits()));
    }
    v
}

/// The omnidirectional robot on two landmarks seen by a bearing and a range each (mounted
/// sensors), servoing to the features at `(1, 0.5, 0.2)`.
fn omni() -> StackScenario {
    let stack = planar_stack(Robot::omnidirectional());
    let desired = stack.measure(&[1.0, 0.5, 0.2]).unwrap();
    let k = stack.features();
    let c = StackController::new(
        &stack,
        DMatrix::identity(k, k),
        desired,
        Inversion::Auto,
        1e6,
        1e-3,
    )
    .unwrap();
    StackScenario::new(stack, c, &[0.0, 0.0, 0.0], 0.01, 8.0, 1e-3, 0.0).unwrap()
}

/// Realisms of `sc`'s sensors that exercise every part of the sampler and stop runs every
/// way: `(name, realism)`.
fn variants(sc: &StackScenario, desired_pose: Option<&[f64]>) -> Vec<(String, StackRealism)> {
    let sensors = sc.stack.sensors();
    let per_sensor = |cam: CameraModel, range: Measurement| -> Vec<SensorRealism> {
        sensors
            .iter()
            .map(|s| SensorRealism {
                measurement: if s.model.is_camera() {
                    let mut cam = cam;
                    if matches!(s.model, SensorModel::Bearing { .. }) {
                        cam.fov[1] = None; // one image axis
                    }
                    Measurement::Camera(cam)
                } else {
                    range
                },
                ..Default::default()
            })
            .collect()
    };
    let noisy = CameraModel {
        pixel_noise: 1.5,
        ..CameraModel::default()
    };
    let noisy_range = Measurement::Range(RangeSensor {
        noise: 0.01,
        ..Default::default()
    });
    let base = StackRealism {
        desired_pose: desired_pose.map(<[f64]>::to_vec),
        ..Default::default()
    };
    let with = |sensors: Vec<SensorRealism>| StackRealism {
        sensors,
        ..base.clone()
    };
    let m = sc.stack.inputs();
    let mut v = vec![
        ("exact".to_string(), base.clone()),
        ("noise".into(), with(per_sensor(noisy, noisy_range))),
        (
            "quantized".into(),
            with(per_sensor(
                CameraModel {
                    quantize: true,
                    ..noisy
                },
                Measurement::Range(RangeSensor {
                    noise: 0.01,
                    resolution: 0.005,
                    ..Default::default()
                }),
            )),
        ),
        (
            "narrow fov".into(),
            with(per_sensor(
                CameraModel {
                    fov: [Some(0.2), Some(0.2)],
                    ..noisy
                },
                noisy_range,
            )),
        ),
        (
            "range out of reach".into(),
            with(per_sensor(
                noisy,
                Measurement::Range(RangeSensor {
                    max_range: 1.0,
                    ..Default::default()
                }),
            )),
        ),
        (
            "wild range noise".into(),
            with(per_sensor(
                noisy,
                Measurement::Range(RangeSensor {
                    noise: 3.0,
                    ..Default::default()
                }),
            )),
        ),
    ];
    for (sps, latency) in [(1, 1), (2, 0), (5, 3), (3, 1)] {
        let mut r = with(per_sensor(noisy, noisy_range));
        r.timing = Some(Timing {
            steps_per_sample: sps,
            latency,
        });
        v.push((format!("period {sps} latency {latency}"), r.clone()));
        // Feed-forward differentiates the readings: on noisy ones it can drive the loop
        // unstable, where round-off grows and no run is comparable to round-off.
        r.sensors.clear();
        r.feedforward = true;
        v.push((format!("period {sps} latency {latency} feed-forward"), r));
    }
    for mode in [Saturation::Clamp, Saturation::Scale] {
        let mut r = with(per_sensor(noisy, noisy_range));
        r.actuator = StackActuator {
            limits: (0..m).map(|i| 0.05 + 0.05 * i as f64).collect(),
            mode,
        };
        r.timing = Some(Timing {
            steps_per_sample: 2,
            latency: 1,
        });
        v.push((format!("{mode:?}"), r));
    }
    v
}

/// The scenarios: the paper's `[Bearing, Range]` unicycle, the omnidirectional robot, the
/// four-point free flyer on image points (and a range), each also with a gain that drives
/// the control past `MAX_CONTROL`; `(name, scenario, desired pose for the depths)`.
fn scenarios() -> Vec<(String, StackScenario, Option<Vec<f64>>)> {
    let mut v = vec![
        (
            "paper".to_string(),
            paper_stack_scenario([1.0, 1.0], [0.0, 2.0], 10.0),
            None,
        ),
        ("omni".into(), omni(), None),
        (
            "four points".into(),
            four_points(true),
            Some(DESIRED.to_vec()),
        ),
    ];
    let hot: Vec<_> = v
        .iter()
        .map(|(name, sc, d)| {
            let mut sc = sc.clone();
            let k = sc.stack.features();
            sc.controller = sc
                .controller
                .with_gain(DMatrix::identity(k, k) * 1e12)
                .unwrap();
            (format!("{name}, huge gain"), sc, d.clone())
        })
        .collect();
    v.extend(hot);
    v
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a.is_nan() && b.is_nan()) || a == b || (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

#[test]
fn the_lane_kernel_is_the_scalar_loop_to_round_off() {
    let mut statuses = std::collections::BTreeSet::new();
    let mut compared = 0;
    for (name, sc, desired_pose) in scenarios() {
        for (label, real) in variants(&sc, desired_pose.as_deref()) {
            if name.ends_with("huge gain") && !real.actuator.limits.is_empty() {
                continue; // bang-bang on the limits: chattering grows round-off
            }
            if name.starts_with("four points") && real.feedforward {
                // With the depths assumed at the goal, `Ĵ u` misses the true rate and the
                // feed-forward drives the flyer away: a diverging run grows round-off.
                continue;
            }
            let prep = real.prepare_for(&sc).unwrap();
            assert!(lanes::plan(&sc, &prep).is_some(), "{name}, {label}");
            for index in 0..3 {
                let what = format!("{name}, {label}, index {index}");
                let pose = &sc.initial_pose;
                let scalar = run(&sc, &sc.controller, &prep, pose, 5, index, 7, None).unwrap();
                let lane = simulate_stack_real(&sc, &real, 5, index, 7).unwrap();
                let (a, b) = (&scalar.trajectory.outcome, &lane.trajectory.outcome);
                assert_eq!(a.status, b.status, "{what}: {a:?} {b:?}");
                assert_eq!(a.samples, b.samples, "{what}");
                statuses.insert(a.status.name());
                let tol = 1e-7;
                let pairs = [
                    (&a.final_pose, &b.final_pose),
                    (&a.final_features, &b.final_features),
                    (&a.final_error, &b.final_error),
                    (&a.peak_input, &b.peak_input),
                ];
                for (x, y) in pairs {
                    for (x, y) in x.iter().zip(y) {
                        assert!(close(*x, *y, tol), "{what}: {a:?} {b:?}");
                    }
                }
                for (x, y) in [
                    (a.path_length, b.path_length),
                    (a.min_range, b.min_range),
                    (a.max_condition, b.max_condition),
                ] {
                    assert!(close(x, y, 1e-6), "{what}: {x} {y}");
                }
                assert!(
                    close(a.convergence_time, b.convergence_time, 1e-12)
                        || (a.convergence_time - b.convergence_time).abs() <= sc.dt * 1.000001,
                    "{what}"
                );
                // The recorded histories, sample by sample.
                let (ha, hb) = (&scalar.trajectory, &lane.trajectory);
                assert_eq!(ha.time, hb.time, "{what}");
                for (x, y) in [
                    (&ha.poses, &hb.poses),
                    (&ha.features, &hb.features),
                    (&ha.controls, &hb.controls),
                    (&ha.condition, &hb.condition),
                    (&scalar.measured, &lane.measured),
                ] {
                    assert_eq!(x.len(), y.len(), "{what}");
                    for (x, y) in x.iter().zip(y) {
                        assert!(close(*x, *y, tol), "{what}: {x} {y}");
                    }
                }
                compared += 1;
            }
        }
    }
    assert!(compared > 100);
    // The cases stop runs every way, so the statuses are compared, not assumed.
    for s in ["converged", "target_lost", "collision", "numerical_failure"] {
        assert!(statuses.contains(s), "{s} not reached: {statuses:?}");
    }
}

#[test]
fn lane_rows_are_the_same_bits_on_every_isa_width_chunking_and_thread_count() {
    let isas = available_isas();
    for (name, sc, desired_pose) in scenarios().into_iter().take(3) {
        let d = sc.stack.pose_dim();
        let mut r = uniform(9);
        let n = 11;
        let poses: Vec<f64> = (0..n)
            .flat_map(|_| {
                sc.initial_pose
                    .iter()
                    .map(|x| x + 0.2 * (r() - 0.5))
                    .collect::<Vec<_>>()
            })
            .collect();
        let reals = variants(&sc, desired_pose.as_deref());
        for (label, real) in reals.iter().step_by(3) {
            let what = format!("{name}, {label}");
            let prep = real.prepare_for(&sc).unwrap();
            let plan = lanes::plan(&sc, &prep).unwrap();
            let single: Vec<Vec<u64>> = (0..n)
                .map(|i| {
                    let mut row = sc.clone();
                    row.initial_pose = poses[d * i..d * (i + 1)].to_vec();
                    let o = simulate_stack_real(&row, real, 3, 40 + i as u64, 0).unwrap();
                    bits(&o.trajectory.outcome)
                })
                .collect();
            let controller = |_: usize| &sc.controller;
            for &isa in &isas {
                for threads in [1, 2] {
                    let opts = BatchOptions {
                        threads: Some(threads),
                        ..Default::default()
                    };
                    for w in [1, 4, 8] {
                        let run = |from: usize, to: usize| {
                            let p = &poses[d * from..d * to];
                            let first = 40 + from as u64;
                            match w {
                                1 => lanes::batch::<1>(
                                    isa,
                                    &plan,
                                    &sc,
                                    &prep,
                                    p,
                                    &controller,
                                    3,
                                    first,
                                    &opts,
                                ),
                                4 => lanes::batch::<4>(
                                    isa,
                                    &plan,
                                    &sc,
                                    &prep,
                                    p,
                                    &controller,
                                    3,
                                    first,
                                    &opts,
                                ),
                                _ => lanes::batch::<8>(
                                    isa,
                                    &plan,
                                    &sc,
                                    &prep,
                                    p,
                                    &controller,
                                    3,
                                    first,
                                    &opts,
                                ),
                            }
                            .unwrap()
                        };
                        let mut rows = run(0, 5);
                        rows.extend(run(5, n));
                        for (i, o) in rows.iter().enumerate() {
                            assert_eq!(
                                bits(o),
                                single[i],
                                "{what}: {isa:?}, W = {w}, {threads} threads, row {i}"
                            );
                        }
                    }
                }
            }
            // And the public batch.
            let whole = simulate_stack_real_batch(
                &sc,
                real,
                &poses,
                StackGains::Scenario,
                3,
                40,
                &BatchOptions::default(),
            )
            .unwrap();
            for (i, o) in whole.iter().enumerate() {
                assert_eq!(bits(o), single[i], "{what}: batch row {i}");
            }
        }
    }
}
