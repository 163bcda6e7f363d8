//! docs/design.md §4: the same seed gives bit-identical summaries for any thread count and any batch split,
//! and different seeds give different rollouts.

use psicert::backend::{Backend, CpuBackend, ReferenceBackend};
use psicert::report::certificate_json;
use psicert::run_fixed;
use psicert::scenario::Scenario;

fn bits(v: &[psicert::RolloutSummary]) -> String {
    // Debug prints every f64 so that it round-trips: equal strings ⇔ equal bits (NaN included).
    format!("{v:?}")
}

fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(f)
}

#[test]
fn thread_count_does_not_matter() {
    for name in ["paper", "crossing"] {
        let sc = Scenario { agents: 3, ..Scenario::preset(name).unwrap() }.valid().unwrap();
        let one = in_pool(1, || CpuBackend.run(&sc, 0..3000).unwrap());
        for threads in [2, 3, 8] {
            let many = in_pool(threads, || CpuBackend.run(&sc, 0..3000).unwrap());
            assert_eq!(bits(&one), bits(&many), "{name}: {threads} threads");
        }
        let r1 = in_pool(1, || ReferenceBackend::default().run(&sc, 0..40).unwrap());
        let r4 = in_pool(4, || ReferenceBackend::default().run(&sc, 0..40).unwrap());
        assert_eq!(bits(&r1), bits(&r4), "{name}: reference backend");
    }
}

#[test]
fn batch_split_does_not_matter() {
    let sc = Scenario::preset("crossing").unwrap().valid().unwrap();
    let whole = CpuBackend.run(&sc, 0..1000).unwrap();
    let mut parts = Vec::new();
    for r in [0..7, 7..500, 500..501, 501..1000] {
        parts.extend(CpuBackend.run(&sc, r).unwrap());
    }
    assert_eq!(bits(&whole), bits(&parts));
    // Indices far apart in the one stream (the reference batch starts at 2^63).
    let hi = 1u64 << 63;
    let a = CpuBackend.run(&sc, hi..hi + 10).unwrap();
    let b = CpuBackend.run(&sc, hi + 5..hi + 10).unwrap();
    assert_eq!(bits(&a[5..]), bits(&b));
}

#[test]
fn certificates_are_reproducible() {
    let sc = Scenario {
        groups: 20,
        calibration_rollouts: 500,
        reference_rollouts: 3000,
        ..Scenario::preset("crossing").unwrap()
    }
    .valid()
    .unwrap();
    let a = certificate_json(&in_pool(1, || run_fixed(&CpuBackend, &sc).unwrap()));
    let b = certificate_json(&in_pool(2, || run_fixed(&CpuBackend, &sc).unwrap()));
    assert_eq!(a, b);
}

#[test]
fn seeds_differ() {
    let a = CpuBackend.run(&Scenario { seed: 1, ..Scenario::default() }.valid().unwrap(), 0..50).unwrap();
    let b = CpuBackend.run(&Scenario { seed: 2, ..Scenario::default() }.valid().unwrap(), 0..50).unwrap();
    assert!(a.iter().zip(&b).all(|(x, y)| x.min_distance != y.min_distance));
}
