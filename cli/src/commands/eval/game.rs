//! `rally eval --game`: the runs driven on game servers (any game of the protocol).

use super::{describe, stages::file_part, Args};
use crate::commands::printer::Printer;
use crate::say;
use anyhow::Result;
use rally_agent::RewardSource;
use rally_eval::{EvalConfig, EvalReport, GameEval};
use rally_records::eval::{ends_line, TABLE_HEADER};
use rally_studies::experiment::Console;
use rally_studies::policy::{run_folder_of, Policy};

/// Each server, on each stage the track names (or its default one).
pub fn on_game_servers(
    args: &Args,
    policy: &Policy,
    label: &str,
    config: &EvalConfig,
) -> Result<()> {
    let stages: Vec<String> = match args.track.as_deref() {
        None | Some("") => vec![String::new()],
        Some(spec) => spec.split(',').map(|s| s.trim().to_string()).collect(),
    };
    let mut rows = String::new();
    let mut count = 0;
    for addr in &args.games {
        for stage in &stages {
            let shown = if stage.is_empty() {
                "its default stage"
            } else {
                stage
            };
            say!(
                "evaluating {} on the game server {addr}, {shown}",
                describe(policy, label, args.untrained, config.action_repeat),
            );
            let game = GameEval {
                addr: addr.clone(),
                stage: stage.clone(),
                reward: args.reward,
                timeout: std::time::Duration::from_secs(30),
            };
            let mut printer = Printer::default();
            printer.eval_started(config.runs);
            let report = rally_eval::evaluate_on_game(&policy.model, &game, config, |run| {
                printer.eval_run(run)
            });
            printer.eval_finished();
            let report = report?;
            let folder = format!("{}-{label}", file_part(&report.stage));
            let out = match &args.out {
                Some(out) if args.games.len() * stages.len() == 1 => out.clone(),
                Some(out) => out.join(folder),
                None => run_folder_of(&policy.file).join("eval").join(folder),
            };
            // The files first: a reader that stops early (`| head`) must not lose them.
            report.write(&out)?;
            say!("wrote {0}/summary.json and {0}/runs.csv", out.display());
            say!("{}", report.table().trim_end());
            say!("{}", ends_line(&report.runs));
            print_return(&report, args.reward);
            rows.push_str(&report.table_row());
            count += 1;
        }
    }
    if count > 1 {
        say!(
            "\nall evaluations ({label}):\n{TABLE_HEADER}{}",
            rows.trim_end()
        );
    }
    Ok(())
}

/// The mean return per run, when a reward was summed.
fn print_return(report: &EvalReport, reward: Option<RewardSource>) {
    if let (Some(reward), Some(mean)) = (reward, report.figures.mean_return) {
        let returns: Vec<f64> = report.runs.iter().filter_map(|r| r.total_reward).collect();
        let (low, high) = returns
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &r| {
                (lo.min(r), hi.max(r))
            });
        let runs = match returns.len() {
            1 => "1 run".to_string(),
            n => format!("{n} runs"),
        };
        say!(
            "mean return per run: {mean:.3} (reward {reward}, {runs}, from {low:.3} to {high:.3})"
        );
    }
}
