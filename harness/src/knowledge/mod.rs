//! Domain knowledge: rule files over an environment's named features, resolved against its
//! actions, evaluated on batches of states as tensor ops (and per state by an interpreter).
//! Also the boolean predicates of omission specs, which share the expression language.

mod policy;
mod program;
mod syntax;

use std::path::{Path, PathBuf};

use anyhow::Result;

pub use policy::{Fallback, RulePolicy};
pub use program::{ActionSpec, Predicate, Prescribed, Prescription, Program};
pub use syntax::Pos;

use crate::envs::{ActionType, EnvSpec};
use crate::error::InputError;

/// A checked rule file.
#[derive(Debug, Clone)]
pub struct RuleSet {
    pub path: PathBuf,
    pub env: String,
    pub program: Program,
    /// The file's leading comment: what knowledge it encodes and where it comes from.
    pub summary: String,
}

impl RuleSet {
    pub fn load(path: &Path, spec: &EnvSpec) -> Result<RuleSet> {
        let text = crate::fsio::read_text(path, "rule file")?;
        RuleSet::parse(&text, path, spec)
    }

    pub fn parse(text: &str, path: &Path, spec: &EnvSpec) -> Result<RuleSet> {
        let located = |pos: Pos, message: &str| located_error(path, text, pos, message);
        let tree = syntax::parse_tree(text).map_err(|e| located(e.pos, &e.message))?;
        let program = Program::resolve(&tree, &spec.features, &action_spec(spec)).map_err(|e| located(e.pos, &e.message))?;
        let summary = text
            .lines()
            .take_while(|line| line.trim_start().starts_with('#') || line.trim().is_empty())
            .filter_map(|line| line.trim_start().strip_prefix('#'))
            .map(str::trim)
            .collect::<Vec<_>>()
            .join(" ")
            .trim()
            .to_string();
        Ok(RuleSet { path: path.to_path_buf(), env: spec.id.clone(), program, summary })
    }
}

pub fn action_spec(spec: &EnvSpec) -> ActionSpec {
    match spec.action_type {
        ActionType::Discrete => ActionSpec::Discrete(spec.actions.clone()),
        ActionType::Continuous => ActionSpec::Continuous(spec.actions.clone()),
    }
}

/// Parse and resolve a predicate written in `file` (at `origin`, the position of its text there,
/// so errors point into the file).
pub fn parse_predicate(text: &str, features: &[String], file: &Path, file_text: &str, origin: Pos) -> Result<Predicate> {
    let shift = |pos: Pos| Pos {
        line: origin.line + pos.line - 1,
        col: if pos.line == 1 { origin.col + pos.col - 1 } else { pos.col },
    };
    let expr = syntax::parse_expr(text).map_err(|e| located_error(file, file_text, shift(e.pos), &e.message))?;
    Predicate::resolve(&expr, features).map_err(|e| located_error(file, file_text, shift(e.pos), &e.message))
}

/// "file:line:col: message", then the line and a caret under the column.
fn located_error(path: &Path, text: &str, pos: Pos, message: &str) -> anyhow::Error {
    let line = text.lines().nth(pos.line.saturating_sub(1)).unwrap_or("");
    let caret = " ".repeat(pos.col.saturating_sub(1));
    anyhow::Error::new(InputError(format!(
        "{}:{}:{}: {message}\n  {} | {line}\n  {} | {caret}^",
        path.display(),
        pos.line,
        pos.col,
        pos.line,
        " ".repeat(pos.line.to_string().len())
    )))
}
