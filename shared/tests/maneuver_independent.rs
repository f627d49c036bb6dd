//! Independent checks of the figure-eight of Section V-A.
//!
//! Nothing here uses the module's input computation: thrust and body rate come
//! from this file's own formulas (a cross product and a finite difference of the
//! thrust direction), the derivatives are checked against finite differences of
//! the positions, and the splines are rebuilt from an 8×8 linear solve of this
//! file's own boundary conditions.

mod maneuver {
    use nalgebra::{SMatrix, SVector, Vector3};
    use quad_ilc_core::maneuver::{FigureEight, FigureEightParams, TrajectorySample};
    use std::f64::consts::PI;
    use std::sync::OnceLock;

    const G: f64 = 9.81;

    /// The paper's example and four other parameter sets: a tighter, shorter
    /// course; a weaker vehicle; a rate bound low enough to slow down the
    /// semicircles; and a larger course with a binding-free thrust_min.
    fn param_sets() -> Vec<FigureEightParams> {
        let d = FigureEightParams::default();
        vec![
            d,
            FigureEightParams {
                length_m: 3.0,
                radius_m: 0.5,
                ..d
            },
            FigureEightParams {
                thrust_max_mps2: 13.0,
                ..d
            },
            FigureEightParams {
                rate_max_dps: 150.0,
                ..d
            },
            FigureEightParams {
                length_m: 6.0,
                radius_m: 1.0,
                thrust_max_mps2: 15.0,
                thrust_min_mps2: 3.0,
                rate_max_dps: 400.0,
                height_m: 2.0,
            },
        ]
    }

    fn designs() -> &'static [(FigureEightParams, FigureEight)] {
        static DESIGNS: OnceLock<Vec<(FigureEightParams, FigureEight)>> = OnceLock::new();
        DESIGNS.get_or_init(|| {
            param_sets()
                .into_iter()
                .map(|p| {
                    let e = FigureEight::design(&p)
                        .unwrap_or_else(|err| panic!("design failed for {p:?}: {err}"));
                    (p, e)
                })
                .collect()
        })
    }

    fn thrust_vector(acc: &Vector3<f64>) -> Vector3<f64> {
        acc + Vector3::new(0.0, 0.0, G)
    }

    /// Body-rate magnitude as |n × j| / a (this file's formula).
    fn rate_cross(s: &TrajectorySample) -> f64 {
        let f = thrust_vector(&s.acceleration);
        let a = f.norm();
        (f / a).cross(&s.jerk).norm() / a
    }

    /// Body-rate magnitude as |dn/dt| by a central difference of the thrust
    /// direction computed from sampled accelerations only.
    fn rate_fd(e: &FigureEight, t: f64) -> f64 {
        let h = 1e-6;
        let n = |t: f64| thrust_vector(&e.sample(t).acceleration).normalize();
        (n(t + h) - n(t - h)).norm() / (2.0 * h)
    }

    fn junction_times(e: &FigureEight) -> [f64; 5] {
        let (tc, ts) = (e.circle_time(), e.spline_time());
        [0.0, tc, tc + ts, 2.0 * tc + ts, 2.0 * tc + 2.0 * ts]
    }

    fn close(a: &Vector3<f64>, b: &Vector3<f64>, tol: f64) -> bool {
        (a - b).norm() <= tol * (1.0 + a.norm().max(b.norm()))
    }

    #[test]
    fn inputs_within_bounds_everywhere() {
        for (p, e) in designs() {
            let n = 40_000;
            let period = e.period();
            let rate_max = p.rate_max_dps.to_radians();
            let (mut max_thrust, mut min_thrust, mut max_rate) = (0.0f64, f64::INFINITY, 0.0f64);
            for i in 0..n {
                let t = period * i as f64 / n as f64;
                let s = e.sample(t);
                let thrust = thrust_vector(&s.acceleration).norm();
                let rate = rate_cross(&s);
                let rate2 = rate_fd(e, t);
                assert!(
                    (rate - rate2).abs() <= 1e-5 * (1.0 + rate),
                    "{p:?} t={t}: rate {rate} vs finite difference {rate2}"
                );
                max_thrust = max_thrust.max(thrust);
                min_thrust = min_thrust.min(thrust);
                max_rate = max_rate.max(rate).max(rate2);
            }
            assert!(
                max_thrust <= p.thrust_max_mps2 * (1.0 + 1e-8),
                "{p:?}: {max_thrust}"
            );
            assert!(min_thrust >= p.thrust_min_mps2, "{p:?}: {min_thrust}");
            assert!(max_rate <= rate_max * (1.0 + 1e-6), "{p:?}: {max_rate}");
            // The design is tight: some bound is reached.
            let thrust_tight = max_thrust >= p.thrust_max_mps2 * (1.0 - 1e-6);
            let rate_tight = max_rate >= rate_max * (1.0 - 1e-3);
            assert!(thrust_tight || rate_tight, "{p:?}: nothing binds");
            // The summary agrees with this sampler.
            let sum = e.summary();
            assert!((sum.max_thrust_mps2 - max_thrust).abs() <= 1e-6 * max_thrust);
            assert!((sum.max_rate_dps - max_rate.to_degrees()).abs() <= 1e-4 * sum.max_rate_dps);
        }
    }

    #[test]
    fn default_splines_are_simple_diagonals() {
        let (_, e) = &designs()[0];
        let (tc, ts) = (e.circle_time(), e.spline_time());
        let mut prev = e.sample(tc).position;
        for i in 1..=1000 {
            let q = e.sample(tc + ts * i as f64 / 1000.0 - 1e-12).position;
            assert!(q.x > prev.x && q.y > prev.y - 1e-12, "{q:?} after {prev:?}");
            prev = q;
        }
    }

    #[test]
    fn default_is_rate_limited_on_the_splines() {
        let (p, e) = &designs()[0];
        let mid = e.circle_time() + 0.5 * e.spline_time();
        let rate = rate_cross(&e.sample(mid));
        assert!(
            (rate.to_degrees() - p.rate_max_dps).abs() < 1e-3,
            "{}",
            rate.to_degrees()
        );
    }

    #[test]
    fn derivatives_match_finite_differences() {
        for (p, e) in designs() {
            let junctions = junction_times(e);
            let h = 1e-5;
            let n = 2_000;
            for i in 0..n {
                let t = e.period() * (i as f64 + 0.37) / n as f64;
                if junctions.iter().any(|tj| (t - tj).abs() < 10.0 * h) {
                    continue;
                }
                let (sm, s0, sp) = (e.sample(t - h), e.sample(t), e.sample(t + h));
                let d = |a: Vector3<f64>, b: Vector3<f64>| (b - a) / (2.0 * h);
                let pairs = [
                    ("velocity", d(sm.position, sp.position), s0.velocity),
                    ("acceleration", d(sm.velocity, sp.velocity), s0.acceleration),
                    ("jerk", d(sm.acceleration, sp.acceleration), s0.jerk),
                ];
                for (name, fd, got) in pairs {
                    assert!(
                        close(&fd, &got, 1e-6),
                        "{p:?} t={t}: {name} {got:?} vs {fd:?}"
                    );
                }
                assert_eq!(s0.position.z, p.height_m);
                assert_eq!(s0.velocity.z, 0.0);
            }
        }
    }

    #[test]
    fn continuous_at_the_four_junctions() {
        for (p, e) in designs() {
            let (l, rs) = (p.length_m, p.radius_m);
            let expected = [[0.0, rs], [0.0, -rs], [l, rs], [l, -rs], [0.0, rs]];
            let eps = 1e-9;
            for (tj, xy) in junction_times(e).into_iter().zip(expected) {
                let (before, after) = (e.sample(tj - eps), e.sample(tj + eps));
                let at = Vector3::new(xy[0], xy[1], p.height_m);
                assert!(close(&before.position, &at, 1e-7), "{p:?} t={tj}");
                assert!(close(&after.position, &at, 1e-7), "{p:?} t={tj}");
                let checks = [
                    ("position", before.position, after.position, 1e-8),
                    ("velocity", before.velocity, after.velocity, 1e-7),
                    (
                        "acceleration",
                        before.acceleration,
                        after.acceleration,
                        1e-6,
                    ),
                    ("jerk", before.jerk, after.jerk, 1e-5),
                ];
                for (name, a, b, tol) in checks {
                    assert!(close(&a, &b, tol), "{p:?} t={tj}: {name} {a:?} vs {b:?}");
                }
                // Hence the inputs are continuous too.
                let (fa, fb) = (
                    thrust_vector(&before.acceleration),
                    thrust_vector(&after.acceleration),
                );
                assert!((fa.norm() - fb.norm()).abs() < 1e-6);
                assert!((rate_cross(&before) - rate_cross(&after)).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn semicircles_have_the_bound_speed() {
        for (p, e) in designs() {
            let rs = p.radius_m;
            let v = PI * rs / e.circle_time();
            let h = (p.thrust_max_mps2.powi(2) - G * G).sqrt();
            let v_thrust = (rs * h).sqrt();
            let rate_at = |v: f64| (v.powi(3) / (rs * rs)) / (v * v / rs).hypot(G);
            if rate_at(v_thrust) <= p.rate_max_dps.to_radians() {
                assert!((v - v_thrust).abs() < 1e-9 * v_thrust, "{p:?}");
            } else {
                assert!(v < v_thrust);
                assert!(
                    (rate_at(v) - p.rate_max_dps.to_radians()).abs() < 1e-6,
                    "{p:?}"
                );
            }
            for k in 0..50 {
                let t = e.circle_time() * (k as f64 + 0.5) / 50.0;
                for (t, cx, turn) in [
                    (t, 0.0, 1.0),
                    (t + e.circle_time() + e.spline_time(), p.length_m, -1.0),
                ] {
                    let s = e.sample(t);
                    let r = s.position - Vector3::new(cx, 0.0, p.height_m);
                    assert!((r.norm() - rs).abs() < 1e-9);
                    assert!((s.velocity.norm() - v).abs() < 1e-9);
                    // Left circle counter-clockwise, right circle clockwise.
                    assert!(turn * r.cross(&s.velocity).z > 0.0);
                }
            }
            // Through (−Rs, 0) and (L + Rs, 0).
            let left = e.sample(0.5 * e.circle_time()).position;
            let right = e.sample(1.5 * e.circle_time() + e.spline_time()).position;
            assert!((left.x + rs).abs() < 1e-9 && left.y.abs() < 1e-9);
            assert!((right.x - p.length_m - rs).abs() < 1e-9 && right.y.abs() < 1e-9);
        }
    }

    #[test]
    fn periodic() {
        for (p, e) in designs() {
            let period = e.period();
            for i in 0..500 {
                let t = period * i as f64 / 500.0 + 1e-4;
                let s = e.sample(t);
                for k in [-3.0, -1.0, 1.0, 2.0, 50.0] {
                    let o = e.sample(t + k * period);
                    let tol = 1e-9 * (1.0 + k.abs());
                    assert!(close(&s.position, &o.position, tol), "{p:?} t={t} k={k}");
                    assert!(close(&s.velocity, &o.velocity, 10.0 * tol));
                    assert!(close(&s.acceleration, &o.acceleration, 100.0 * tol));
                }
            }
        }
    }

    #[test]
    fn splines_cross_between_the_obstacles() {
        for (p, e) in designs() {
            let (tc, ts, l) = (e.circle_time(), e.spline_time(), p.length_m);
            let centre = Vector3::new(0.5 * l, 0.0, p.height_m);
            let a = e.sample(tc + 0.5 * ts);
            let b = e.sample(2.0 * tc + 1.5 * ts);
            assert!(
                (a.position - centre).norm() < 1e-9,
                "{p:?}: {:?}",
                a.position
            );
            assert!(
                (b.position - centre).norm() < 1e-9,
                "{p:?}: {:?}",
                b.position
            );
            // A real crossing, not a touch: the directions differ clearly, one
            // spline heading +x, the other −x. (By symmetry both have the same
            // y-velocity there; it is positive for the paper's values, but for a
            // tight course such as L = 3 m, Rs = 0.5 m the shortest spline is
            // S-shaped and passes the centre heading in −y.)
            assert!(a.velocity.x > 0.0 && b.velocity.x < 0.0);
            assert!((a.velocity.y - b.velocity.y).abs() < 1e-9 * (1.0 + a.velocity.norm()));
            let sin = a.velocity.normalize().cross(&b.velocity.normalize()).norm();
            assert!(sin > 0.3, "{p:?}: {sin}");
            // Each spline goes from one side of the x axis to the other (an odd
            // number of times).
            for start in [tc, 2.0 * tc + ts] {
                let mut changes = 0;
                let mut prev = e.sample(start + 1e-9).position.y;
                for i in 1..=1000 {
                    let y = e.sample(start + ts * i as f64 / 1000.0 - 1e-9).position.y;
                    if (y > 0.0) != (prev > 0.0) {
                        changes += 1;
                    }
                    prev = y;
                }
                assert_eq!(changes % 2, 1, "{p:?}");
                let heading_up = e.sample(start + 0.5 * ts).velocity.y > 0.0;
                assert_eq!(changes == 1, heading_up, "{p:?}: {changes} crossings");
            }
        }
    }

    #[test]
    fn time_scaling_identities() {
        for (p, e) in designs() {
            let period = e.period();
            for &lambda in &[0.5, 0.7, 0.85, 1.0, 1.2] {
                let scaled_period = period / lambda;
                let h = 1e-5;
                for i in 0..200 {
                    let t = scaled_period * (i as f64 + 0.5) / 200.0;
                    let s = e.sample_scaled(t, lambda);
                    let n = e.sample(lambda * t);
                    assert_eq!(s.position, n.position);
                    assert!(close(&s.velocity, &(n.velocity * lambda), 1e-14));
                    assert!(close(
                        &s.acceleration,
                        &(n.acceleration * lambda.powi(2)),
                        1e-14
                    ));
                    assert!(close(&s.jerk, &(n.jerk * lambda.powi(3)), 1e-14));
                    let o = e.sample_scaled(t + scaled_period, lambda);
                    assert!(close(&s.position, &o.position, 1e-9), "{p:?} λ={lambda}");
                    // The scaled derivatives are the derivatives in scaled time.
                    let (m, q) = (
                        e.sample_scaled(t - h, lambda),
                        e.sample_scaled(t + h, lambda),
                    );
                    let fd = (q.position - m.position) / (2.0 * h);
                    if junction_times(e)
                        .iter()
                        .all(|tj| (lambda * t - tj).abs() > 1e-3)
                    {
                        assert!(close(&fd, &s.velocity, 1e-6), "{p:?} λ={lambda} t={t}");
                        let fd = (q.velocity - m.velocity) / (2.0 * h);
                        assert!(close(&fd, &s.acceleration, 1e-6));
                    }
                    // Slower flight needs less of the bounds.
                    if lambda < 1.0 {
                        assert!(thrust_vector(&s.acceleration).norm() <= p.thrust_max_mps2);
                    }
                }
            }
        }
    }

    /// This file's own seventh-order polynomial: an 8×8 solve in normalised time
    /// for the position, velocity, acceleration and jerk at both ends. Returns a
    /// function giving (position, velocity, acceleration, jerk) per axis at time
    /// `tau` into the spline.
    fn own_spline(
        start: [[f64; 2]; 4],
        end: [[f64; 2]; 4],
        duration: f64,
    ) -> impl Fn(f64) -> [[f64; 2]; 4] {
        let falling = |i: usize, k: usize| -> f64 { ((i + 1 - k)..=i).map(|m| m as f64).product() };
        let mut m = SMatrix::<f64, 8, 8>::zeros();
        for k in 0..4 {
            for i in 0..8 {
                if i == k {
                    m[(k, i)] = falling(i, k);
                }
                if i >= k {
                    m[(4 + k, i)] = falling(i, k);
                }
            }
        }
        let lu = m.lu();
        let mut coeffs = [[0.0; 8]; 2];
        for (axis, c) in coeffs.iter_mut().enumerate() {
            let mut rhs = SVector::<f64, 8>::zeros();
            for k in 0..4 {
                rhs[k] = start[k][axis] * duration.powi(k as i32);
                rhs[4 + k] = end[k][axis] * duration.powi(k as i32);
            }
            let x = lu.solve(&rhs).expect("regular");
            c.copy_from_slice(x.as_slice());
        }
        move |tau: f64| {
            let sigma = tau / duration;
            let mut out = [[0.0; 2]; 4];
            for (k, o) in out.iter_mut().enumerate() {
                for axis in 0..2 {
                    o[axis] = (k..8)
                        .map(|i| falling(i, k) * coeffs[axis][i] * sigma.powi((i - k) as i32))
                        .sum::<f64>()
                        / duration.powi(k as i32);
                }
            }
            out
        }
    }

    /// End state of the left semicircle and start state of the right one, from
    /// this file's circle formulas (speed v, radius Rs).
    fn spline_a_ends(p: &FigureEightParams, v: f64) -> ([[f64; 2]; 4], [[f64; 2]; 4]) {
        let rs = p.radius_m;
        let w = v / rs;
        let start = [[0.0, -rs], [v, 0.0], [0.0, v * w], [-v * w * w, 0.0]];
        let end = [[p.length_m, rs], [v, 0.0], [0.0, -v * w], [-v * w * w, 0.0]];
        (start, end)
    }

    /// Worst relative violation of the bounds along a spline (0 if none), with
    /// extra samples approaching both ends.
    fn worst_violation(
        p: &FigureEightParams,
        spline: &impl Fn(f64) -> [[f64; 2]; 4],
        duration: f64,
    ) -> f64 {
        let n = 20_000;
        let mut taus: Vec<f64> = (0..=n).map(|i| duration * i as f64 / n as f64).collect();
        let mut d = duration / n as f64;
        for _ in 0..30 {
            d *= 0.5;
            taus.push(d);
            taus.push(duration - d);
        }
        let mut worst = 0.0f64;
        for tau in taus {
            let [_, _, a, j] = spline(tau);
            let s = TrajectorySample {
                position: Vector3::zeros(),
                velocity: Vector3::zeros(),
                acceleration: Vector3::new(a[0], a[1], 0.0),
                jerk: Vector3::new(j[0], j[1], 0.0),
            };
            let thrust = thrust_vector(&s.acceleration).norm();
            let rate = rate_cross(&s);
            worst = worst
                .max(thrust / p.thrust_max_mps2 - 1.0)
                .max(1.0 - thrust / p.thrust_min_mps2.max(f64::MIN_POSITIVE))
                .max(rate / p.rate_max_dps.to_radians() - 1.0);
        }
        worst
    }

    #[test]
    fn splines_match_an_independent_solve_and_are_shortest() {
        for (p, e) in designs() {
            let (tc, ts) = (e.circle_time(), e.spline_time());
            let v = PI * p.radius_m / tc;
            let (start, end) = spline_a_ends(p, v);
            let own = own_spline(start, end, ts);
            for i in 0..=500 {
                let tau = ts * i as f64 / 500.0;
                let s = e.sample(tc + tau);
                let [q, dq, ddq, _] = own(tau);
                let tol = 1e-7;
                assert!((s.position.x - q[0]).abs() < tol && (s.position.y - q[1]).abs() < tol);
                assert!((s.velocity.x - dq[0]).abs() < tol && (s.velocity.y - dq[1]).abs() < tol);
                assert!((s.acceleration.x - ddq[0]).abs() < 1e-6 * (1.0 + ddq[0].abs()));
                // Spline B is spline A mirrored in the x axis and run backwards.
                let b = e.sample(2.0 * tc + 2.0 * ts - tau);
                assert!((b.position.x - q[0]).abs() < tol && (b.position.y + q[1]).abs() < tol);
            }
            // Feasible at the designed duration, infeasible when 0.1 % shorter.
            assert!(worst_violation(p, &own, ts) < 1e-8, "{p:?}");
            let shorter = 0.999 * ts;
            let (start, end) = spline_a_ends(p, v);
            let own_short = own_spline(start, end, shorter);
            let w = worst_violation(p, &own_short, shorter);
            assert!(
                w > 1e-7,
                "{p:?}: a 0.1 % shorter spline is feasible too ({w})"
            );
        }
    }

    #[test]
    fn summary_matches_own_sampling() {
        for (p, e) in designs() {
            let s = e.summary();
            let n = 100_000;
            let (mut length, mut max_speed) = (0.0, 0.0f64);
            let mut prev = e.sample(0.0).position;
            for i in 1..=n {
                let q = e.sample(e.period() * i as f64 / n as f64);
                length += (q.position - prev).norm();
                prev = q.position;
                max_speed = max_speed.max(q.velocity.norm());
            }
            assert!(
                (s.path_length_m - length).abs() < 1e-6 * length,
                "{p:?}: {s:?} {length}"
            );
            assert!(
                (s.max_speed_mps - max_speed).abs() < 1e-6 * max_speed,
                "{p:?}"
            );
            assert!((s.period_s - 2.0 * (e.circle_time() + e.spline_time())).abs() < 1e-12);
            assert!((s.mean_speed_mps - length / s.period_s).abs() < 1e-6 * s.mean_speed_mps);
            assert_eq!(s.circle_time_s, Some(e.circle_time()));
            assert_eq!(s.spline_time_s, Some(e.spline_time()));
            assert_eq!(e.params(), p);
        }
    }

    #[test]
    fn other_sets_differ_sensibly() {
        let d = &designs();
        let base = d[0].1.summary();
        // A weaker vehicle flies the same course more slowly.
        let weak = d[2].1.summary();
        assert!(weak.period_s > base.period_s && weak.max_thrust_mps2 <= 13.0 * (1.0 + 1e-9));
        // A rate bound below the circle's rate slows the semicircles down.
        let slow = &d[3].1;
        assert!(slow.circle_time() > d[0].1.circle_time());
    }
}
