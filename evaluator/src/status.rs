//! The evaluator's status on the bus: the last evaluation's figures per stage and the best so
//! far, as JSON under `rally/<run>/evaluation` (any zenoh client prints it).

use crate::config::StageGroup;
use crate::outputs::Best;
use crate::round::RoundResult;
use rally_bus::Keys;
use rally_records::RunEnd;
use serde::{Deserialize, Serialize};

/// `rally/<run>/evaluation`.
pub fn evaluation_key(keys: &Keys) -> String {
    format!("{}/evaluation", keys.prefix())
}

/// One stage of the last evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageLine {
    pub stage: String,
    pub group: StageGroup,
    pub distance_m: f64,
    pub speed_kmh: f64,
    pub hits_per_km: Option<f64>,
    /// Share of the runs that ended stuck.
    pub stuck: f64,
}

/// The last evaluation and the best one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalStatus {
    pub version: u64,
    pub env_steps: u64,
    pub stages: Vec<StageLine>,
    /// Mean of the held-out stages' distances per run (None without held-out stages).
    pub held_out_distance_m: Option<f64>,
    pub training_distance_m: Option<f64>,
    pub best: Option<Best>,
    /// Whether this evaluation became the best.
    pub became_best: bool,
    /// Seconds the evaluation took, rests included.
    pub seconds: f64,
}

impl EvalStatus {
    pub fn of(
        version: u64,
        env_steps: u64,
        round: &RoundResult,
        best: Option<&Best>,
        became_best: bool,
    ) -> EvalStatus {
        EvalStatus {
            version,
            env_steps,
            stages: round
                .stages
                .iter()
                .map(|s| StageLine {
                    stage: s.stage.clone(),
                    group: s.group,
                    distance_m: s.figures.mean_distance_m,
                    speed_kmh: s.figures.mean_speed_kmh,
                    hits_per_km: s.figures.hits_per_km,
                    stuck: s.share(RunEnd::Stuck),
                })
                .collect(),
            held_out_distance_m: round.group_distance_m(StageGroup::HeldOut),
            training_distance_m: round.group_distance_m(StageGroup::Training),
            best: best.cloned(),
            became_best,
            seconds: round.seconds,
        }
    }

    pub fn to_json(&self) -> Vec<u8> {
        serde_json::to_vec(self).expect("plain data serialises")
    }

    /// The status from bytes off the bus; `None` for anything else.
    pub fn from_json(bytes: &[u8]) -> Option<EvalStatus> {
        serde_json::from_slice(bytes).ok()
    }

    /// One line: `eval v812: held-out 212 m (desert 230, forest 194), training 401 m; best v812`.
    pub fn line(&self) -> String {
        let group = |g: StageGroup, mean: Option<f64>| {
            let stages: Vec<String> = self
                .stages
                .iter()
                .filter(|s| s.group == g)
                .map(|s| format!("{} {:.0}", s.stage, s.distance_m))
                .collect();
            mean.map(|m| format!("{} {m:.0} m/run ({})", g.name(), stages.join(", ")))
        };
        let parts: Vec<String> = [
            group(StageGroup::HeldOut, self.held_out_distance_m),
            group(StageGroup::Training, self.training_distance_m),
        ]
        .into_iter()
        .flatten()
        .collect();
        let best = match &self.best {
            Some(best) if self.became_best => format!("new best (v{})", best.version),
            Some(best) => format!("best v{} {:.0} m", best.version, best.score_m),
            None => "no best yet".into(),
        };
        format!("eval v{}: {}; {best}", self.version, parts.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(stage: &str, group: StageGroup, distance_m: f64) -> StageLine {
        StageLine {
            stage: stage.into(),
            group,
            distance_m,
            speed_kmh: 50.0,
            hits_per_km: Some(1.0),
            stuck: 0.1,
        }
    }

    #[test]
    fn one_line_names_each_group_and_the_best() {
        let best = Best {
            version: 7,
            env_steps: 700,
            score_m: 150.0,
            unix_s: 0.0,
        };
        let status = EvalStatus {
            version: 9,
            env_steps: 900,
            stages: vec![
                line("desert", StageGroup::HeldOut, 120.4),
                line("forest", StageGroup::HeldOut, 99.6),
                line("coast", StageGroup::Training, 400.0),
            ],
            held_out_distance_m: Some(110.0),
            training_distance_m: Some(400.0),
            best: Some(best),
            became_best: false,
            seconds: 30.0,
        };
        assert_eq!(
            status.line(),
            "eval v9: held-out 110 m/run (desert 120, forest 100), training 400 m/run (coast 400); best v7 150 m"
        );
        let back = EvalStatus::from_json(&status.to_json()).unwrap();
        assert_eq!(back, status);
        assert_eq!(EvalStatus::from_json(b"{\"version\": 1}"), None);
    }
}
