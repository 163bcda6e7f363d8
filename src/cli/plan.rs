//! `psicert plan`: the rollouts each bound needs to certify a target with at most K events.

use anyhow::Result;
use clap::Args;
use psicert::report;
use std::fmt::Write as _;
use std::process::ExitCode;

#[derive(Args, Debug)]
pub(crate) struct PlanArgs {
    /// The probability ε to certify P[event] below.
    #[arg(long, value_name = "EPS")]
    pub(crate) target: f64,
    /// Confidence parameter δ (the certificate holds with probability 1 − δ).
    #[arg(long, value_name = "D")]
    pub(crate) delta: f64,
    /// Events allowed among the rollouts.
    #[arg(long, value_name = "K", default_value_t = 0)]
    pub(crate) allow: u64,
}

pub(crate) fn plan(args: &PlanArgs) -> Result<ExitCode> {
    super::check_target(args.target, args.delta)?;
    use psicert::sequential::{first_look, n_bernstein, n_clopper_pearson, n_hoeffding, PLAN_LIMIT};
    let show = |n: Option<u64>| n.map_or(format!("more than 10^{}", PLAN_LIMIT.ilog10()), |n| n.to_string());
    let (k, e, d) = (args.allow, args.target, args.delta);
    let mut out = format!(
        "rollouts needed to certify P[event] < {} with confidence 1 - delta, delta = {}, and at most {k} event(s):\n",
        report::sig(e),
        report::sig(d)
    );
    let _ = writeln!(out, "  {:<34} {:>20}", "Clopper-Pearson (exact)", show(n_clopper_pearson(k, e, d)));
    let _ = writeln!(out, "  {:<34} {:>20}", "empirical Bernstein (Theorem 3)", show(n_bernstein(k, e, d)));
    let _ = writeln!(out, "  {:<34} {:>20}", "Hoeffding", show(n_hoeffding(k, e, d)));
    let _ = writeln!(out, "  {:<34} {:>20}", "sequential certify, first look", show(first_look(e, d)));
    super::print(&out)?;
    Ok(ExitCode::SUCCESS)
}
