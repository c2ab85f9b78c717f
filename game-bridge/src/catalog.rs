//! The stages a server offers and how it finds them: the default stage, built-in names,
//! generated stages by name (`generated:SEED`), and stage files only when the server allows them.
//! Built stages are cached and shared read-only by all sessions, since building one takes far
//! longer than a Hello (15 ms for a 5 km generated stage, 50 ms for an 8 km built-in).

use crate::error::ProtocolError;
use indexmap::IndexMap;
use rally_proto::game::ErrorCode;
use rally_sim::stage::generate::{self, GeneratedName};
use rally_sim::{Stage, StageError};
use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard};

/// How many generated stages a server keeps built: a training pool names hundreds, and each
/// stage holds about 0.5 MB (docs/stages.md), so the least recently used ones are dropped.
pub const GENERATED_CACHE_STAGES: usize = 64;

/// The stages a server offers and how it finds them, shared by all its sessions.
pub struct StageCatalog {
    default_stage: Arc<Stage>,
    allow_stage_files: bool,
    /// Built-in stages, each built once: there are only five.
    built_in: Mutex<HashMap<String, Arc<Stage>>>,
    /// Generated stages by canonical name, least recently used first.
    generated: Mutex<IndexMap<String, Arc<Stage>>>,
    generated_capacity: usize,
}

impl StageCatalog {
    /// Loads the default stage now so that a bad `--track` fails at start, not at the first
    /// client.
    pub fn new(default_stage: &str, allow_stage_files: bool) -> Result<Self, StageError> {
        Self::with_generated_capacity(default_stage, allow_stage_files, GENERATED_CACHE_STAGES)
    }

    fn with_generated_capacity(
        default_stage: &str,
        allow_stage_files: bool,
        generated_capacity: usize,
    ) -> Result<Self, StageError> {
        let stage = Arc::new(Stage::load(default_stage)?);
        let mut built_in = HashMap::new();
        if Stage::built_in_names().contains(&default_stage) {
            built_in.insert(default_stage.to_string(), Arc::clone(&stage));
        }
        Ok(Self {
            default_stage: stage,
            allow_stage_files,
            built_in: Mutex::new(built_in),
            generated: Mutex::new(IndexMap::new()),
            generated_capacity,
        })
    }

    pub fn default_stage(&self) -> &Arc<Stage> {
        &self.default_stage
    }

    /// The stage a Hello asks for: empty means the default, then built-in names, then
    /// generated names, then (only if the server allows it) a file path.
    pub(crate) fn resolve(&self, requested: &str) -> Result<Arc<Stage>, ProtocolError> {
        if requested.is_empty() {
            return Ok(Arc::clone(&self.default_stage));
        }
        let built_in_names = Stage::built_in_names();
        if built_in_names.contains(&requested) {
            let mut cache = lock(&self.built_in);
            if let Some(stage) = cache.get(requested) {
                return Ok(Arc::clone(stage));
            }
            let stage = Arc::new(Stage::load(requested).map_err(|err| {
                ProtocolError::new(ErrorCode::Internal, format!("built-in stage: {err}"))
            })?);
            cache.insert(requested.to_string(), Arc::clone(&stage));
            return Ok(stage);
        }
        if generate::is_generated(requested) {
            return self.generated(requested);
        }
        if !self.allow_stage_files {
            return Err(ProtocolError::new(
                ErrorCode::UnknownStage,
                format!(
                    "no built-in stage {requested:?} (one of {}, or generated:SEED); this \
                     server does not load stage files (start it with --allow-stage-files)",
                    built_in_names.join(", ")
                ),
            ));
        }
        match Stage::load(requested) {
            Ok(stage) => Ok(Arc::new(stage)),
            Err(err @ StageError::NotFound { .. }) => {
                Err(ProtocolError::new(ErrorCode::UnknownStage, err.to_string()))
            }
            Err(err) => Err(ProtocolError::new(
                ErrorCode::InvalidArgument,
                format!("stage file refused: {err}"),
            )),
        }
    }

    /// A generated stage by name, from the cache or built now.
    fn generated(&self, requested: &str) -> Result<Arc<Stage>, ProtocolError> {
        let name = GeneratedName::parse(requested)
            .map_err(|err| ProtocolError::new(ErrorCode::UnknownStage, err.to_string()))?;
        // Two spellings of one stage (`generated:7`, `generated:7:snow`) share an entry.
        let key = name.canonical();
        if key == self.default_stage.name() {
            return Ok(Arc::clone(&self.default_stage));
        }
        {
            let mut cache = lock(&self.generated);
            if let Some(index) = cache.get_index_of(&key) {
                let last = cache.len() - 1;
                cache.move_index(index, last);
                return Ok(Arc::clone(&cache[last]));
            }
        }
        // Built outside the lock so that Hellos for cached stages need not wait; two sessions
        // asking for the same new stage at once may both build it, which costs only time.
        let stage = Arc::new(generate::generate(name.seed, name.theme).map_err(|err| {
            ProtocolError::new(ErrorCode::Internal, format!("generated stage: {err}"))
        })?);
        let mut cache = lock(&self.generated);
        cache.insert(key, Arc::clone(&stage));
        while cache.len() > self.generated_capacity {
            cache.shift_remove_index(0);
        }
        Ok(stage)
    }

    /// How many generated stages are built and kept now.
    pub fn generated_cached(&self) -> usize {
        lock(&self.generated).len()
    }
}

/// A poisoned lock only means another session panicked mid-insert; a map of built stages is
/// still a valid cache.
fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_stages_are_cached_by_canonical_name_and_bounded() {
        let catalog = StageCatalog::with_generated_capacity("coast", false, 2).unwrap();
        let first = catalog.resolve("generated:7").unwrap();
        // The seed's own theme spelled out is the same stage, from the cache.
        let again = catalog.resolve("generated:7:snow").unwrap();
        assert!(Arc::ptr_eq(&first, &again));
        assert_eq!(catalog.generated_cached(), 1);
        catalog.resolve("generated:8").unwrap();
        // Using 7 makes 8 the least recently used: 9 pushes 8 out, not 7.
        catalog.resolve("generated:7").unwrap();
        catalog.resolve("generated:9").unwrap();
        assert_eq!(catalog.generated_cached(), 2);
        assert!(Arc::ptr_eq(
            &first,
            &catalog.resolve("generated:7").unwrap()
        ));
        assert_eq!(catalog.generated_cached(), 2);
    }

    #[test]
    fn a_generated_default_stage_is_not_built_twice() {
        let catalog = StageCatalog::new("generated:3", false).unwrap();
        assert_eq!(catalog.default_stage().name(), "generated:3");
        let stage = catalog.resolve("generated:3").unwrap();
        assert!(Arc::ptr_eq(&stage, catalog.default_stage()));
        assert_eq!(catalog.generated_cached(), 0);
    }

    #[test]
    fn malformed_generated_names_are_unknown_stages_saying_why() {
        let catalog = StageCatalog::new("coast", false).unwrap();
        for (name, says) in [
            ("generated:", "is not a whole number"),
            ("generated:abc", "\"abc\" is not a whole number"),
            ("generated:1:lava", "no theme \"lava\""),
        ] {
            let err = catalog.resolve(name).unwrap_err();
            assert_eq!(err.code, ErrorCode::UnknownStage, "{name}");
            assert!(err.message.contains(says), "{name}: {}", err.message);
        }
    }
}
