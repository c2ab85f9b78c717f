//! `rally experiment`'s arguments as clap reads them.

use super::*;
use clap::Parser;

/// `rally experiment`'s arguments alone.
#[derive(Parser, Debug)]
struct Cli {
    #[command(subcommand)]
    study: Study,
}

fn parse(args: &[&str]) -> Result<Study, clap::Error> {
    let argv = ["experiment"].iter().chain(args).copied();
    Cli::try_parse_from(argv).map(|cli| cli.study)
}

#[test]
fn generalisation_evaluates_on_training_and_held_out_stages_by_default() {
    let Study::Generalisation(args) = parse(&["generalisation"]).unwrap() else {
        panic!("not the generalisation study");
    };
    assert_eq!(
        args.eval_tracks,
        ["coast", "mountain", "snow", "desert", "forest"]
    );
    assert_eq!((args.study.minutes, args.study.eval_runs), (10.0, 10));

    let Study::Generalisation(args) = parse(&[
        "generalisation",
        "--minutes",
        "0.3",
        "--eval-runs",
        "2",
        "--eval-max-frames",
        "200",
        "--eval-tracks",
        "forest,generated:7",
        "--variants",
        "coast,generated",
        "--",
        "--workers",
        "1",
    ])
    .unwrap() else {
        panic!("not the generalisation study");
    };
    assert_eq!(args.eval_tracks, ["forest", "generated:7"]);
    assert_eq!(args.study.variants, ["coast", "generated"]);
    assert_eq!(args.study.train_args, ["--workers", "1"]);
    assert_eq!(
        (
            args.study.minutes,
            args.study.eval_runs,
            args.study.eval_max_frames
        ),
        (0.3, 2, 200)
    );
    // The variants are the stages trained on: no --track.
    assert!(parse(&["generalisation", "--track", "snow"]).is_err());
}

#[test]
fn comparisons_keep_their_training_stage() {
    let Study::Reward(args) = parse(&["reward", "--track", "snow", "--seed", "3"]).unwrap() else {
        panic!("not the reward study");
    };
    assert_eq!((args.track.as_str(), args.study.seed), ("snow", 3));
    assert!(args.eval_tracks.is_empty());
}
