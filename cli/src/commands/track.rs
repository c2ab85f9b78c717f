//! `rally track`: lists the stages and draws a top-down map of one (`rally_plot::stage_map`).

use crate::say;
use anyhow::{Context, Result};
use clap::{Args as ClapArgs, Subcommand};
use rally_sim::stage::generate::theme_name;
use rally_sim::Stage;
use std::path::PathBuf;

#[derive(ClapArgs, Debug)]
pub struct Args {
    #[command(subcommand)]
    pub action: Action,
}

#[derive(Subcommand, Debug)]
pub enum Action {
    /// Lists the built-in stages with their lengths, and the family of generated ones.
    List,
    /// Writes a top-down map of a stage and prints its figures.
    Show(ShowArgs),
}

#[derive(ClapArgs, Debug)]
pub struct ShowArgs {
    /// A built-in stage name (coast, mountain, snow, desert, forest), a generated stage
    /// (generated:SEED or generated:SEED:THEME) or a stage file.
    pub name: String,
    /// Where to write the map.
    #[arg(long, default_value = "map.png")]
    pub out: PathBuf,
    /// Longest side of the map, pixels (100 to 16000).
    #[arg(long, default_value_t = 1600, value_parser = clap::value_parser!(u32).range(100..=16000))]
    pub size: u32,
}

pub fn run(args: Args) -> Result<()> {
    match args.action {
        Action::List => {
            for name in Stage::built_in_names() {
                let stage = Stage::load(name)?;
                let role = if Stage::TRAINING.contains(&name) {
                    "training"
                } else {
                    "held-out"
                };
                say!(
                    "{name:14} {:6.2} km  {role:9} {}",
                    stage.length_m() / 1000.0,
                    stage.description()
                );
            }
            say!(
                "{:14} {:>6} km  {:9} any seed; theme by seed % 5 (coast, mountain, snow, desert, \
                 forest) or generated:SEED:THEME; never a shipped layout",
                "generated:SEED",
                "2-8",
                "generated"
            );
            Ok(())
        }
        Action::Show(show) => run_show(show),
    }
}

fn run_show(args: ShowArgs) -> Result<()> {
    let stage = Stage::load(&args.name)?;
    let (width, height) = rally_plot::stage_map(&stage, args.size, &args.out)
        .with_context(|| format!("cannot write the map to {}", args.out.display()))?;
    let facts = rally_plot::stage_facts(&stage);
    say!(
        "stage      {} ({} scenery)",
        stage.name(),
        theme_name(stage.theme())
    );
    say!("length     {:.2} km", stage.length_m() / 1000.0);
    say!(
        "checkpoints {} (every 100 m; big dots every km)",
        stage.checkpoints_m().len()
    );
    say!(
        "climb      {:.0} m, tightest radius {:.0} m",
        facts.climb_m,
        facts.tightest_radius_m
    );
    for (surface, km) in &facts.surface_km {
        say!("surface    {surface:8} {km:.2} km");
    }
    say!(
        "objects    {} side objects, {} barriers",
        stage.objects().len(),
        stage.barriers().len()
    );
    say!("map        {} ({width}x{height})", args.out.display());
    Ok(())
}
