//! The step configuration: geometry, deposition, recording and the solver
//! parameters, with the reference ("paper") values as defaults and a
//! reduced ("demo") variant. Unknown keys are refused.

use serde::{Deserialize, Serialize};

use crate::error::{positive, CdError, Result};
use crate::params::Parameters;

/// Everything that defines a step, its deposit and its recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StepConfig {
    /// Number of moving grains. Paper: 5572.
    pub grains: usize,
    /// Smallest grain diameter, in metres. Paper: 0.004.
    pub diameter_min: f64,
    /// Largest grain diameter, in metres. Paper: 0.006.
    pub diameter_max: f64,
    /// Width R of the deposition box, in metres. Paper: 0.6 (120 d).
    pub width: f64,
    /// Length of the glued rough floor, in units of the width. Default 4.
    pub floor_length: f64,
    /// Spacing of the loose initial lattice, in units of `diameter_max`. Default 1.1.
    pub initial_spacing: f64,
    /// A deposit is at rest when the largest grain speed stays below
    /// `rest_speed` sqrt(g d) over `rest_frames` frames. Default 1e-3.
    pub rest_speed: f64,
    /// Consecutive frames at rest that end a deposit. Default 10.
    pub rest_frames: u32,
    /// A deposit not at rest after this long (s) is an error. Default 20.
    pub max_deposit_time: f64,
    /// Steps between two recorded frames. Default 5 (1 ms at dt = 2e-4 s).
    pub frame_interval: u32,
    /// Time stepping and contact laws.
    pub solver: Parameters,
}

impl Default for StepConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl StepConfig {
    /// The reference set-up of SPEC.md section 1.
    pub fn paper() -> Self {
        StepConfig {
            grains: 5572,
            diameter_min: 0.004,
            diameter_max: 0.006,
            width: 0.6,
            floor_length: 4.0,
            initial_spacing: 1.1,
            rest_speed: 1e-3,
            rest_frames: 10,
            max_deposit_time: 20.0,
            frame_interval: 5,
            solver: Parameters::default(),
        }
    }

    /// A reduced step (600 grains, 40 d wide, about 14 d high) that deposits
    /// and collapses in seconds; same grains and laws as the paper.
    pub fn demo() -> Self {
        StepConfig {
            grains: 600,
            width: 0.2,
            ..Self::paper()
        }
    }

    /// Parses a TOML document (unknown keys and bad values are errors naming them).
    pub fn from_toml(text: &str) -> Result<Self> {
        let table = parse_toml(text)?;
        let named = solver_keys(&table);
        Self::from_toml_table(table, &named)
    }

    /// Parses a TOML document of changes to `base`, table by table (the
    /// `cdsolver --demo --config` form): its keys over the base's, and its
    /// solver fields choose the acceleration as in [`StepConfig::from_toml`].
    pub fn from_toml_over(base: &StepConfig, text: &str) -> Result<Self> {
        let user = parse_toml(text)?;
        let named = solver_keys(&user);
        let mut merged =
            parse_toml(&toml::to_string(base).expect("a StepConfig always serialises"))?;
        merge(&mut merged, user);
        Self::from_toml_table(merged, &named)
    }

    /// The config of `table`, whose solver table names `named` (the
    /// acceleration: [`Parameters::choose_acceleration`]).
    fn from_toml_table(table: toml::Table, named: &[String]) -> Result<Self> {
        // The crate's message alone: its Display puts the field on a second line.
        Self::deserialize_named(toml::Value::Table(table), named, |e| {
            e.message().to_string()
        })
    }

    /// The config `de` gives, whose solver table names `named`; a type error
    /// is one line naming the field ("`grains`: invalid type ..."), the
    /// error's text from `message`.
    fn deserialize_named<'de, D: serde::Deserializer<'de>>(
        de: D,
        named: &[String],
        message: impl FnOnce(D::Error) -> String,
    ) -> Result<Self> {
        let mut cfg: StepConfig = serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            let text = message(e.into_inner());
            CdError::Config(with_solver_hint(if path == "." {
                text
            } else {
                format!("`{path}`: {text}")
            }))
        })?;
        cfg.solver
            .choose_acceleration(|k| named.iter().any(|n| n == k));
        cfg.validate()?;
        Ok(cfg)
    }

    /// Parses a JSON document (the Python layer's way in).
    pub fn from_json(text: &str) -> Result<Self> {
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| CdError::Config(e.to_string()))?;
        let named: Vec<String> = match value.get("solver") {
            Some(serde_json::Value::Object(t)) => t.keys().cloned().collect(),
            _ => Vec::new(),
        };
        Self::deserialize_named(value, &named, |e| e.to_string())
    }

    /// The config as JSON (what run.json records).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("a StepConfig always serialises")
    }

    /// Checks every field, naming the first one out of its domain.
    pub fn validate(&self) -> Result<()> {
        if self.grains == 0 {
            return Err(CdError::invalid("grains", 0, "an integer >= 1"));
        }
        positive("diameter_min", self.diameter_min)?;
        positive("diameter_max", self.diameter_max)?;
        if self.diameter_min > self.diameter_max {
            return Err(CdError::invalid(
                "diameter_min",
                self.diameter_min,
                format!("at most diameter_max = {}", self.diameter_max),
            ));
        }
        positive("width", self.width)?;
        if self.width < 2.0 * self.initial_spacing * self.diameter_max {
            return Err(CdError::invalid(
                "width",
                self.width,
                // Say which fields make the cell: a huge diameter_max or
                // initial_spacing shows up here, as a width too small.
                format!(
                    "at least two lattice cells, 2 x initial_spacing x diameter_max = \
                     2 x {} x {} = {} m",
                    self.initial_spacing,
                    self.diameter_max,
                    2.0 * self.initial_spacing * self.diameter_max
                ),
            ));
        }
        if !(self.floor_length.is_finite() && self.floor_length >= 1.0) {
            return Err(CdError::invalid(
                "floor_length",
                self.floor_length,
                "a number >= 1 (in widths)",
            ));
        }
        if !(self.initial_spacing.is_finite() && self.initial_spacing >= 1.0) {
            return Err(CdError::invalid(
                "initial_spacing",
                self.initial_spacing,
                "a number >= 1",
            ));
        }
        positive("rest_speed", self.rest_speed)?;
        if self.rest_frames == 0 {
            return Err(CdError::invalid("rest_frames", 0, "an integer >= 1"));
        }
        positive("max_deposit_time", self.max_deposit_time)?;
        if self.frame_interval == 0 {
            return Err(CdError::invalid("frame_interval", 0, "an integer >= 1"));
        }
        self.solver.validate().map_err(|e| match e {
            CdError::InvalidParameter {
                field,
                value,
                expected,
            } => CdError::InvalidParameter {
                field: format!("solver.{field}"),
                value,
                expected,
            },
            other => other,
        })
    }

    /// Mean grain diameter of the size distribution, in metres.
    pub fn mean_diameter(&self) -> f64 {
        0.5 * (self.diameter_min + self.diameter_max)
    }

    /// Time between two frames, in seconds.
    pub fn frame_time(&self) -> f64 {
        self.frame_interval as f64 * self.solver.dt
    }
}

fn parse_toml(text: &str) -> Result<toml::Table> {
    text.parse()
        .map_err(|e: toml::de::Error| CdError::Config(e.to_string()))
}

/// The fields a document's solver table names.
fn solver_keys(table: &toml::Table) -> Vec<String> {
    match table.get("solver") {
        Some(toml::Value::Table(t)) => t.keys().cloned().collect(),
        _ => Vec::new(),
    }
}

/// Overlays `user` on `base`, table by table.
fn merge(base: &mut toml::Table, user: toml::Table) {
    for (k, v) in user {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(u)) => merge(b, u),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// An unknown step field that is a solver parameter (`friction` written
/// beside `grains`) is a common slip: the message says where it belongs.
fn with_solver_hint(message: String) -> String {
    let Some(rest) = message.split("unknown field `").nth(1) else {
        return message;
    };
    let field = rest.split('`').next().unwrap_or_default();
    let solver = serde_json::to_value(Parameters::default()).expect("parameters serialise");
    if field.is_empty() || solver.get(field).is_none() {
        return message;
    }
    format!(
        "{message} (`{field}` is a solver parameter: it belongs in the `solver` table, \
         [solver] in a step config, [step.solver] in a sweep file)"
    )
}
