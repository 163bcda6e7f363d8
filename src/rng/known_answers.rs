//! Philox4x32-10 against Random123's known-answer vectors, and value stability of the samplers
//! (docs/design.md §4): a change of stream changes every certificate, so it must be caught here.

use super::*;

fn hex(s: &str) -> u32 {
    u32::from_str_radix(s, 16).unwrap()
}

#[test]
fn philox_known_answers() {
    let text = include_str!("../../tests/fixtures/philox4x32_10_kat.txt");
    let mut checked = 0;
    for line in text.lines().filter(|l| !l.starts_with('#') && !l.trim().is_empty()) {
        let f: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(f[0], "philox4x32");
        let rounds: u32 = f[1].parse().unwrap();
        let ctr = [hex(f[2]), hex(f[3]), hex(f[4]), hex(f[5])];
        let key = [hex(f[6]), hex(f[7])];
        let expected = [hex(f[8]), hex(f[9]), hex(f[10]), hex(f[11])];
        assert_eq!(philox4x32(rounds, ctr, key), expected, "{line}");
        if rounds == 10 {
            assert_eq!(philox4x32_10(ctr, key), expected);
        }
        checked += 1;
    }
    assert_eq!(checked, 3);
}

#[test]
fn counter_layout_is_stable() {
    // Key = (seed lo, seed hi); counter = (p lo, p hi, word2, word3).
    assert_eq!(philox4x32_10([1, 2, 3, 4], [5, 6]), [0xc0c839bc, 0x889c87c5, 0x61986739, 0x2d4623d0]);
    let s = Stream::new(0x1234_5678_9abc_def0, (1u64 << 63) + 5);
    let raw = philox4x32_10([5, 0x8000_0000, 9, 0x2000_0000], [0x9abc_def0, 0x1234_5678]);
    assert_eq!(s.uniforms(9, 0x2000_0000), raw.map(u01));
    assert_eq!(s.uniforms(9, 0x2000_0000), [0.9956253, 0.90263945, 0.6666255, 0.67240417]);
}

#[test]
fn sampler_values_are_stable() {
    let s = Stream::new(42, 7);
    assert_eq!(s.uniforms(0, 0), [0.35836047, 0.40808558, 0.09033817, 0.18132716]);
    assert_eq!(s.noise(3, 1, 2, 0.05), [0.036080908, -0.004203671, 0.0]);
    assert_eq!(s.noise(3, 2, 3, 0.05), [-0.022828376, -0.0019664764, 0.040992267]);
    let c = sample_initial(&s, 3, 2, InitShape::Box { lo: 0.0, hi: 13.4 }, 1.0);
    assert!(c.ok);
    assert_eq!(c.positions, vec![[4.80203, 5.4683466, 0.0], [11.398416, 11.162009, 0.0], [6.0173, 12.331612, 0.0]]);
    assert_eq!(c.goals, vec![[11.686842, 12.459021, 0.0], [4.508195, 0.8530739, 0.0], [1.0423559, 8.748001, 0.0]]);
    // The circle uses cos/sin, which may differ by an ulp between platforms (docs/design.md §4).
    let c = sample_initial(&s, 3, 3, InitShape::Circle { radius: 2.0 }, 1.0);
    let expected =
        [[-1.6070051, 1.0471613, -0.5665581], [0.7102115, -1.236349, 1.4025123], [1.7451121, -0.95553803, -0.2037909]];
    for (p, e) in c.positions.iter().zip(expected) {
        for d in 0..3 {
            assert!((p[d] - e[d]).abs() < 1e-6, "{p:?} vs {e:?}");
        }
    }
    for (g, p) in c.goals.iter().zip(&c.positions) {
        assert_eq!(*g, p.map(|v| -v));
    }
}

#[test]
fn initial_configurations_are_separated() {
    for p in 0..2000 {
        let s = Stream::new(3, p);
        for (shape, dim) in [(InitShape::Box { lo: 0.0, hi: 4.0 }, 2), (InitShape::Circle { radius: 1.0 }, 3)] {
            let c = sample_initial(&s, 3, dim, shape, 1.0);
            assert!(c.ok);
            for i in 0..3 {
                for j in i + 1..3 {
                    let d2: f32 = (0..3).map(|d| (c.positions[i][d] - c.positions[j][d]).powi(2)).sum();
                    assert!(d2 >= 1.0, "rollout {p}: pair {i}-{j} at {}", d2.sqrt());
                }
            }
        }
    }
}

#[test]
fn impossible_configuration_is_reported() {
    // Three agents 5 apart on a circle of radius 1 cannot exist.
    let c = sample_initial(&Stream::new(1, 1), 3, 2, InitShape::Circle { radius: 1.0 }, 5.0);
    assert!(!c.ok);
}

#[test]
fn noise_is_uniform_in_the_ball() {
    // Mean ≈ 0 and E‖v‖² = n/(n+2) for the uniform ball in R^n.
    for dim in [2usize, 3] {
        let (mut m, mut r2) = ([0.0f64; 3], 0.0f64);
        let n = 40_000;
        for p in 0..n {
            let w = Stream::new(9, p).noise(0, 0, dim, 1.0);
            for d in 0..3 {
                m[d] += f64::from(w[d]);
            }
            r2 += w.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>();
        }
        let expect = dim as f64 / (dim as f64 + 2.0);
        assert!((r2 / n as f64 - expect).abs() < 0.01, "dim {dim}: E‖v‖² = {}", r2 / n as f64);
        for d in 0..dim {
            assert!((m[d] / n as f64).abs() < 0.01);
        }
    }
}

#[test]
fn built_in_known_answers_match_the_fixture() {
    let text = include_str!("../../tests/fixtures/philox4x32_10_kat.txt");
    let rows: Vec<Vec<u32>> =
        text.lines().filter(|l| !l.starts_with('#')).map(|l| l.split_whitespace().skip(2).map(hex).collect()).collect();
    assert_eq!(rows.len(), KAT_VECTORS.len());
    for (r, (ctr, key, out)) in rows.iter().zip(KAT_VECTORS) {
        assert_eq!(&r[..4], &ctr);
        assert_eq!(&r[4..6], &key);
        assert_eq!(&r[6..10], &out);
    }
}
