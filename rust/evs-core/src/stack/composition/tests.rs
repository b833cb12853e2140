use super::*;
use crate::error::EvsError;
use crate::stack::fixtures::*;
use crate::stack::{Mount, Robot, Sensor, SensorModel};
use nalgebra::{DMatrix, DVector, Matrix3, Rotation3};
use proptest::prelude::*;

/// Every robot with the stack of its space: (name, stack).
fn all_pairs() -> Vec<(&'static str, Stack)> {
    vec![
        ("unicycle", planar_stack(Robot::unicycle())),
        ("omnidirectional", planar_stack(Robot::omnidirectional())),
        ("custom planar", planar_stack(custom_planar())),
        ("free_flyer", spatial_stack(Robot::free_flyer())),
        ("custom spatial", spatial_stack(custom_spatial())),
    ]
}

fn pose_for(space: Space, a: &[f64; 6]) -> Vec<f64> {
    match space {
        // Heading within ±0.3 rad and the robot within 2 m of the origin keep every
        // landmark in front of every camera.
        Space::Planar => vec![2.0 * a[0], 2.0 * a[1], 0.3 * a[2]],
        Space::Spatial => vec![
            a[0],
            a[1],
            0.5 * a[2],
            0.25 * a[3],
            0.25 * a[4],
            0.25 * a[5],
        ],
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    /// `ṡ = J u` for every sensor model on every robot, with identity, offset and rotated
    /// mounts and custom `M`: the central difference of the forward model `s = h(ℓ(g))` along
    /// the flow `g · exp(t M u)` equals `J u`; and `J = J_h J_ℓ M` as a product.
    #[test]
    fn j_matches_finite_differences_along_the_flow(
        a in prop::array::uniform6(-1.0f64..1.0),
        us in prop::array::uniform6(-2.0f64..2.0),
    ) {
        for (name, stack) in all_pairs() {
            let space = stack.space();
            let pose = pose_for(space, &a);
            let u = DVector::from_column_slice(&us[..stack.inputs()]);
            let xi = stack.robot().actuation() * &u;
            let j = stack.interaction_matrix(&pose).unwrap();
            let fd = central(|t| stack.measure(&flow(space, &pose, &xi, t)).unwrap(), 1e-6);
            let ju = &j * &u;
            prop_assert!(vrel(&fd, &ju) < 1e-6, "{name}: fd {fd} vs J u {ju}");
            let (jh, jl, m) = stack.jacobians(&pose).unwrap();
            let points = space.point_dim() * stack.landmarks().len();
            prop_assert_eq!(jh.shape(), (stack.features(), points));
            prop_assert_eq!(jl.shape(), (points, space.twist_dim()));
            prop_assert!(rel(&(jh * jl * m), &j) < 1e-13, "{name}: product of maps");
        }
    }

    /// The general path on the paper's stack is the paper's closed-form `J` (eq. 14).
    #[test]
    fn paper_stack_reproduces_the_closed_form(
        x in -3.0f64..3.0,
        y in -3.0f64..3.0,
        th in -0.4f64..0.4,
    ) {
        let stack = paper_stack();
        let pose = [x, y, th];
        let s = stack.measure(&pose).unwrap();
        let closed = crate::jacobian::interaction_matrix(&nalgebra::Vector2::new(s[0], s[1]), 1.0);
        let general = stack.interaction_matrix(&pose).unwrap();
        let closed = DMatrix::from_column_slice(2, 2, closed.as_slice());
        prop_assert!((&general - &closed).amax() <= 1e-12 * closed.amax(), "{general} vs {closed}");
        let p = crate::landmark::landmark_map_xyt(
            &nalgebra::Vector3::new(x, y, th),
            &nalgebra::Point2::new(6.0, 3.0),
        );
        let s2 = crate::feature::feature_map(&p, 1.0);
        prop_assert!(
            (s[0] - s2[0]).abs() <= 1e-14 * (1.0 + s2[0].abs())
                && (s[1] - s2[1]).abs() <= 1e-14 * s2[1]
        );
    }

    /// `J_ℓ` on SE(3) composed with the image point is Chaumette's interaction matrix of a
    /// normalised point, scaled by `λ`, its columns `(v_c, ω_c)` reordered to the body's
    /// `(ω, v)` through the mount: `ω_c = R_mᵀ ω`, `v_c = R_mᵀ (v + ω × t_m)`.
    #[test]
    fn image_point_is_the_classic_interaction_matrix(
        a in prop::array::uniform6(-1.0f64..1.0), t in prop::array::uniform3(-0.3f64..0.3),
        r in prop::array::uniform3(-0.3f64..0.3), lambda in 0.2f64..3.0,
    ) {
        for mount in [Mount::optical(), tilted_optical(t, r)] {
            let sensor =
                Sensor::new(SensorModel::ImagePoint { focal_length: lambda }, 0).with_mount(mount);
            let stack =
                Stack::new(Robot::free_flyer(), vec![[5.0, 1.0, -0.5]], vec![sensor]).unwrap();
            let pose = pose_for(Space::Spatial, &a);
            let j = stack.interaction_matrix(&pose).unwrap();
            // The point in the camera frame, independently.
            let g = iso3(&pose);
            let p_b = g.inverse_transform_point(&nalgebra::Point3::new(5.0, 1.0, -0.5)).coords;
            let (rm, tm) = (mount.rotation(), mount.translation());
            let pc = rm.transpose() * (p_b - tm);
            let (x, y, z) = (pc.x / pc.z, pc.y / pc.z, pc.z);
            #[rustfmt::skip]
            let l = DMatrix::from_row_slice(2, 6, &[
                -1.0 / z, 0.0, x / z, x * y, -(1.0 + x * x), y,
                0.0, -1.0 / z, y / z, 1.0 + y * y, -x * y, -x,
            ]) * lambda;
            // [v_c; ω_c] = T [ω; v].
            let rt = rm.transpose();
            let mut tw = DMatrix::zeros(6, 6);
            tw.view_mut((0, 0), (3, 3)).copy_from(&(-rt * tm.cross_matrix()));
            tw.view_mut((0, 3), (3, 3)).copy_from(&rt);
            tw.view_mut((3, 0), (3, 3)).copy_from(&rt);
            let classic = l * tw;
            prop_assert!(rel(&j, &classic) < 1e-12, "{j} vs {classic}");
        }
    }
}

#[test]
fn stacks_are_assembled_in_sensor_order() {
    let stack = spatial_stack(Robot::free_flyer());
    assert_eq!(
        (stack.features(), stack.inputs(), stack.pose_dim()),
        (6, 6, 6)
    );
    assert_eq!(
        (0..4).map(|i| stack.feature_offset(i)).collect::<Vec<_>>(),
        vec![0, 2, 4, 5]
    );
    // Planar landmarks drop z.
    assert_eq!(planar_stack(Robot::unicycle()).landmarks()[1].z, 0.0);
    // J_h is block-sparse: sensor 0 (landmark 0) has no entries on landmark 1's columns.
    let (jh, _, _) = stack.jacobians(&[0.0; 6]).unwrap();
    assert!(jh.view((0, 3), (2, 6)).iter().all(|&x| x == 0.0));
    assert!(jh.view((0, 0), (2, 3)).iter().any(|&x| x != 0.0));
}

#[test]
fn optical_default_sees_the_paper_target() {
    // One image point on a free flyer at the origin: the target (6, 3, 0) is at X = −3, Z = 6.
    let stack = Stack::new(
        Robot::free_flyer(),
        vec![[6.0, 3.0, 0.0]],
        vec![Sensor::new(
            SensorModel::ImagePoint { focal_length: 1.0 },
            0,
        )],
    )
    .unwrap();
    assert_eq!(stack.measure(&[0.0; 6]).unwrap().as_slice(), &[-0.5, 0.0]);
    // Yawing left by atan(1/2) centres it.
    let yaw = 0.5f64.atan();
    let s = stack.measure(&[0.0, 0.0, 0.0, 0.0, 0.0, yaw]).unwrap();
    assert!(s.amax() < 1e-15, "{s}");
}

#[test]
fn out_of_domain_names_landmark_and_sensor() {
    let stack = planar_stack(Robot::unicycle());
    // Facing away: every camera has its landmark behind.
    let e = stack.measure(&[0.0, 0.0, 3.0]).unwrap_err();
    let msg = e.to_string();
    assert!(
        matches!(e, EvsError::OutOfDomain(_))
            && msg.contains("landmark 0")
            && msg.contains("sensor 0 (bearing)"),
        "{msg}"
    );
    let fov = Stack::new(
        Robot::unicycle(),
        vec![[6.0, 3.0, 0.0]],
        vec![Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0).with_fov(0.5)],
    )
    .unwrap();
    let msg = fov
        .interaction_matrix(&[0.0, 0.0, 0.0])
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("field of view") && msg.contains("sensor 0"),
        "{msg}"
    );
    assert!(fov.measure(&[0.0, 0.0, 0.5f64.atan()]).is_ok());
    // A range sensor exactly at its landmark.
    let r = Stack::new(
        Robot::unicycle(),
        vec![[1.0, 0.0, 0.0]],
        vec![Sensor::new(SensorModel::Range, 0)],
    )
    .unwrap();
    assert!(
        r.jacobians(&[1.0, 0.0, 0.0])
            .unwrap_err()
            .to_string()
            .contains("at sensor 0")
    );
    // 6 − 1e-300 rounds to 6: the landmark is at depth 0, behind the camera (not an overflow).
    let e = paper_stack()
        .measure(&[6.0 - 1e-300, 3.0 - 1e10, 0.0])
        .unwrap_err();
    assert!(
        matches!(e, EvsError::OutOfDomain(_))
            && e.to_string()
                .contains("landmark 0 is behind sensor 0 (bearing): depth 0.0"),
        "{e}"
    );
    // Overflow of the features is refused, not returned: γ = 1e10 / 1e-300.
    let origin = Stack::new(
        Robot::unicycle(),
        vec![[0.0, 0.0, 0.0]],
        vec![Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0)],
    )
    .unwrap();
    let e = origin.measure(&[-1e-300, -1e10, 0.0]).unwrap_err();
    assert!(
        matches!(e, EvsError::OutOfDomain(_)) && e.to_string().contains("feature vector overflows"),
        "{e}"
    );
    assert!(paper_stack().measure(&[6.0 - 1e-310, -1e300, 0.0]).is_err());
}

#[test]
fn bad_stacks_are_refused() {
    let bearing = Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0);
    let img = Sensor::new(SensorModel::ImagePoint { focal_length: 1.0 }, 0);
    let e = Stack::new(
        Robot::unicycle(),
        vec![[1.0, 0.0, 0.0]],
        vec![bearing, Sensor::new(SensorModel::Range, 1)],
    )
    .unwrap_err();
    assert!(
        matches!(
            &e,
            EvsError::InvalidField { name, .. } if name == "sensors[1].landmark"
        ) && e
            .to_string()
            .starts_with("invalid sensors[1].landmark = 1: the stack has 1"),
        "{e}"
    );
    assert!(
        Stack::new(Robot::free_flyer(), vec![[1.0, 0.0, 0.0]], vec![bearing])
            .unwrap_err()
            .to_string()
            .contains("sensor 0 (bearing)")
    );
    assert!(
        Stack::new(Robot::omnidirectional(), vec![[1.0, 0.0, 0.0]], vec![img])
            .unwrap_err()
            .to_string()
            .contains("sensor 0 (image_point)")
    );
    let e = Stack::new(
        Robot::unicycle(),
        vec![[1.0, 0.0, 0.0], [f64::NAN, 0.0, 0.0]],
        vec![bearing],
    )
    .unwrap_err();
    assert!(
        e.to_string().contains("landmarks") && e.to_string().contains("row 1"),
        "{e}"
    );
    assert!(matches!(
        Stack::new(Robot::unicycle(), vec![], vec![bearing]),
        Err(EvsError::Shape {
            name: "landmarks",
            ..
        })
    ));
    assert!(matches!(
        Stack::new(Robot::unicycle(), vec![[1.0, 0.0, 0.0]], vec![]),
        Err(EvsError::Shape {
            name: "sensors",
            ..
        })
    ));
    // Planar z is ignored, even if not finite.
    assert!(Stack::new(Robot::unicycle(), vec![[1.0, 0.0, f64::NAN]], vec![bearing]).is_ok());
    let s = paper_stack();
    assert!(matches!(
        s.measure(&[0.0; 6]),
        Err(EvsError::Shape { name: "pose", .. })
    ));
    assert!(
        s.interaction_matrix(&[0.0, f64::INFINITY, 0.0])
            .unwrap_err()
            .to_string()
            .contains("pose")
    );
}

#[test]
fn planar_mount_is_the_planar_frame() {
    // A planar mount is the spatial mount about z: both give the same sensor-frame point.
    let p = Mount::from_vector(Space::Planar, &[0.3, -0.2, 0.7]).unwrap();
    let s = Mount::from_vector(Space::Spatial, &[0.3, -0.2, 0.0, 0.0, 0.0, 0.7]).unwrap();
    assert!((p.rotation() - s.rotation()).amax() < 1e-15 && p.translation() == s.translation());
    let r: Matrix3<f64> = *Rotation3::from_axis_angle(&nalgebra::Vector3::z_axis(), 0.7).matrix();
    assert!((p.rotation() - r).amax() < 1e-15);
}

#[test]
fn overflowing_rotations_name_the_pose_or_mount() {
    // A rotation vector beyond ~1.3e154 has a NaN rotation matrix: refused as the pose, not
    // reported as a landmark or feature overflow.
    let stack = spatial_stack(Robot::free_flyer());
    let pose = [0.0, 0.0, 0.0, 0.0, 1e155, 0.0];
    for e in [
        stack.measure(&pose).unwrap_err(),
        stack.interaction_matrix(&pose).unwrap_err(),
        stack.jacobians(&pose).unwrap_err(),
    ] {
        assert!(
            matches!(&e, EvsError::InvalidParameter { name: "pose", .. })
                && e.to_string().contains("rotation vector overflows"),
            "{e}"
        );
    }
    // A huge rotation vector whose norm is finite is a valid pose (the frame is defined).
    assert!(!matches!(
        stack.measure(&[0.0, 0.0, 0.0, 0.0, 0.0, 1e150]),
        Err(EvsError::InvalidParameter { .. })
    ));
    // The reviewer's case: a mount whose rotation overflows never reaches `measure`.
    let e = Mount::from_vector(Space::Spatial, &[0.0, 0.0, 0.0, 1e155, 0.0, 0.0]).unwrap_err();
    assert!(
        matches!(&e, EvsError::InvalidParameter { name: "mount", .. }),
        "{e}"
    );
}
