//! Independent checks of every kind of maneuver (issue 17), as the
//! figure-eight has them in `maneuver_independent.rs`: the inputs the path
//! needs, computed here from its positions alone (finite differences and our
//! own flatness formulas), stay within the bounds (3)–(4) and reach one of
//! them (the fastest period); position to snap are continuous at every joint
//! and across the period; the time scaling by λ is eqs. (25)–(27).

use quad_ilc_core::maneuver::{
    CircleShape, FigureEight, FigureEightParams, Maneuver, ManeuverError, ManeuverKind,
    ManeuverParams, Plane, Shape, WaypointsShape,
};
use quad_ilc_core::math::Vec3;

const G: f64 = 9.81;

/// Every kind, with the variants that matter (a vertical circle, speed hints).
fn kinds() -> Vec<(&'static str, ManeuverParams)> {
    let mut vertical = ManeuverParams::default_of(ManeuverKind::Circle);
    vertical.shape = Shape::Circle(CircleShape {
        plane: Plane::Xz,
        ..CircleShape::default()
    });
    let mut hinted = ManeuverParams::default_of(ManeuverKind::Waypoints);
    hinted.shape = Shape::Waypoints(WaypointsShape {
        speed_mps: vec![2.0, 1.0, 1.0, 1.0, 2.0, 3.0, 3.0, 3.0],
        ..WaypointsShape::default()
    });
    let mut file = ManeuverParams::default_of(ManeuverKind::File);
    let csv = format!(
        "{}/../launch/maneuvers/bean.csv",
        env!("CARGO_MANIFEST_DIR")
    );
    file.load_file(csv.clone(), &std::fs::read_to_string(&csv).unwrap())
        .unwrap();
    if let Shape::File(f) = &mut file.shape {
        f.harmonics = 12;
    }
    vec![
        ("circle", ManeuverParams::default_of(ManeuverKind::Circle)),
        ("vertical circle", vertical),
        (
            "lissajous",
            ManeuverParams::default_of(ManeuverKind::Lissajous),
        ),
        (
            "waypoints",
            ManeuverParams::default_of(ManeuverKind::Waypoints),
        ),
        ("waypoints with speed hints", hinted),
        ("file", file),
    ]
}

/// Velocity, acceleration, jerk and snap by central differences of the
/// position only.
fn differences(m: &Maneuver, t: f64, h: f64) -> [Vec3; 4] {
    let p = |k: f64| m.sample(t + k * h).position;
    let (m2, m1, p0, p1, p2) = (p(-2.0), p(-1.0), p(0.0), p(1.0), p(2.0));
    [
        (p1 - m1) / (2.0 * h),
        (p1 - p0 * 2.0 + m1) / (h * h),
        (p2 - p1 * 2.0 + m1 * 2.0 - m2) / (2.0 * h * h * h),
        (p2 - p1 * 4.0 + p0 * 6.0 - m1 * 4.0 + m2) / (h * h * h * h),
    ]
}

/// Our own flatness: thrust |a + g e3| and thrust-direction rate.
fn inputs(acc: Vec3, jerk: Vec3) -> (f64, f64) {
    let f = acc + Vec3::new(0.0, 0.0, G);
    let a = f.norm();
    let n = f / a;
    (a, (jerk - n * n.dot(&jerk)).norm() / a)
}

#[test]
fn inputs_stay_within_the_bounds_and_reach_one_of_them() {
    for (name, params) in kinds() {
        let m = Maneuver::design(&params).unwrap_or_else(|e| panic!("{name}: {e}"));
        let t = m.period();
        let h = t * 1e-4;
        let b = m.bounds();
        let (mut a_max, mut a_min, mut w_max) = (0.0f64, f64::INFINITY, 0.0f64);
        for i in 0..20_000 {
            let d = differences(&m, t * i as f64 / 20_000.0, h);
            let (a, w) = inputs(d[1], d[2]);
            (a_max, a_min, w_max) = (a_max.max(a), a_min.min(a), w_max.max(w.to_degrees()));
        }
        // Finite differences are good to about 1e-6 relative here.
        assert!(
            a_max <= b.thrust_max_mps2 * (1.0 + 1e-4),
            "{name}: thrust {a_max}"
        );
        assert!(
            a_min >= b.thrust_min_mps2 * (1.0 - 1e-4),
            "{name}: thrust {a_min}"
        );
        assert!(
            w_max <= b.rate_max_dps * (1.0 + 1e-4),
            "{name}: rate {w_max}"
        );
        let reached = [
            a_max / b.thrust_max_mps2,
            b.thrust_min_mps2 / a_min,
            w_max / b.rate_max_dps,
        ]
        .into_iter()
        .fold(0.0, f64::max);
        assert!(reached > 0.999, "{name}: no bound reached ({reached})");
        // The report agrees with the independent sampler.
        let f = m.feasibility();
        assert!(f.feasible, "{name}");
        assert!((f.max_thrust.value - a_max).abs() < 1e-3 * a_max, "{name}");
        assert!(
            (f.max_rate.value - w_max).abs() < 1e-3 * w_max.max(1.0),
            "{name}"
        );
        let at = m.sample(f.max_thrust.time_s).position;
        assert!(
            (at - Vec3::from(f.max_thrust.position_m)).norm() < 1e-9,
            "{name}"
        );
    }
}

#[test]
fn the_period_is_the_shortest_feasible_one() {
    for (name, params) in kinds() {
        let m = Maneuver::design(&params).unwrap();
        let t = m.period();
        let mut faster = params.clone();
        faster.period_s = Some(0.99 * t);
        match Maneuver::design(&faster) {
            Err(ManeuverError::PeriodInfeasible { fastest_s, .. }) => {
                assert_eq!(fastest_s, t, "{name}")
            }
            other => panic!("{name}: 1 % faster should break a bound: {other:?}"),
        }
        let mut slower = params.clone();
        slower.period_s = Some(1.01 * t);
        let s = Maneuver::design(&slower).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(s.period(), 1.01 * t);
        assert!(s.feasibility().feasible);
    }
}

#[test]
fn position_to_snap_are_continuous_at_every_joint_and_across_the_period() {
    for (name, params) in kinds() {
        let m = Maneuver::design(&params).unwrap();
        let t = m.period();
        let eps = 1e-9 * t;
        let mut at: Vec<f64> = m.joints();
        at.push(0.0);
        for &tj in &at {
            let (before, after) = (m.derivatives(tj - eps), m.derivatives(tj + eps));
            for k in 0..5 {
                let scale = 1.0 + after[k].norm();
                assert!(
                    (before[k] - after[k]).norm() < 1e-5 * scale,
                    "{name}: derivative {k} jumps at t = {tj}: {:?} against {:?}",
                    before[k],
                    after[k]
                );
            }
        }
        // Periodic: the same state a period later, and the analytic
        // derivatives match the differences of the position.
        for i in 0..40 {
            let s = t * (i as f64 + 0.37) / 40.0;
            let (a, b) = (m.derivatives(s), m.derivatives(s + t));
            for k in 0..5 {
                assert!((a[k] - b[k]).norm() < 1e-7 * (1.0 + a[k].norm()), "{name}");
            }
            let d = differences(&m, s, t * 1e-3);
            for k in 0..4 {
                let tol = 2e-3 * (1.0 + a[k + 1].norm()) * (1.0 + 10.0 * k as f64);
                assert!(
                    (d[k] - a[k + 1]).norm() < tol,
                    "{name}: derivative {} at {s}: analytic {:?}, differences {:?}",
                    k + 1,
                    a[k + 1],
                    d[k]
                );
            }
        }
    }
}

#[test]
fn time_scaling_is_the_paper_s_and_a_longer_period_is_the_same_path() {
    for (name, params) in kinds() {
        let m = Maneuver::design(&params).unwrap();
        let lambda = 0.7;
        let mut slow = params.clone();
        slow.period_s = Some(m.period() / lambda);
        let s = Maneuver::design(&slow).unwrap();
        for i in 0..50 {
            let t = s.period() * i as f64 / 50.0;
            let a = m.sample_scaled(t, lambda);
            let b = s.sample(t);
            let direct = m.sample(lambda * t);
            assert!((a.position - direct.position).norm() < 1e-12, "{name}");
            assert!(
                (a.velocity - direct.velocity * lambda).norm() < 1e-12,
                "{name}"
            );
            assert!(
                (a.jerk - direct.jerk * lambda.powi(3)).norm() < 1e-9,
                "{name}"
            );
            for (x, y) in [
                (a.position, b.position),
                (a.velocity, b.velocity),
                (a.acceleration, b.acceleration),
                (a.jerk, b.jerk),
            ] {
                assert!((x - y).norm() < 1e-9 * (1.0 + x.norm()), "{name} at {t}");
            }
        }
    }
}

#[test]
fn the_figure_eight_kind_is_today_s_figure_eight_bit_for_bit() {
    let e = FigureEight::design(&FigureEightParams::default()).unwrap();
    let m = Maneuver::design(&ManeuverParams::default()).unwrap();
    assert_eq!(m.period(), e.period());
    assert_eq!(m.summary(), e.summary());
    for i in 0..1000 {
        let t = 0.0137 * i as f64 - 3.0;
        assert_eq!(m.sample(t), e.sample(t));
        assert_eq!(m.sample_scaled(t, 0.7), e.sample_scaled(t, 0.7));
    }
    // Its snap is finite and jumps only at the four junctions.
    let joints = m.joints();
    assert_eq!(joints.len(), 4);
    let eps = 1e-9;
    for i in 0..200 {
        let t = m.period() * (i as f64 + 0.5) / 200.0;
        if joints.iter().all(|j| (t - j).abs() > 1e-3) {
            let (a, b) = (m.derivatives(t - eps)[4], m.derivatives(t + eps)[4]);
            assert!((a - b).norm() < 1e-4 * (1.0 + a.norm()));
        }
    }
}

#[test]
fn lissajous_moves_in_z() {
    let m = Maneuver::design(&ManeuverParams::default_of(ManeuverKind::Lissajous)).unwrap();
    let zs: Vec<f64> = (0..100)
        .map(|i| m.sample(m.period() * i as f64 / 100.0).position.z)
        .collect();
    let (lo, hi) = zs
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), z| {
            (l.min(*z), h.max(*z))
        });
    assert!(hi - lo > 0.55 && hi - lo < 0.61, "{lo}..{hi}");
}
