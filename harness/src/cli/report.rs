//! `exid report`: tables and figures of a sweep folder's finished cells.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::printer::Printer;

#[derive(Debug, Args)]
pub struct ReportArgs {
    /// Sweep folders (made by `exid sweep SPEC --out DIR`, locally or by a scheduler) or report
    /// folders (made by `exid report`, whose runs.json keeps what they read): several merge into
    /// one report, as if one folder held all their cells (a suite reported in parts).
    #[arg(required = true, value_name = "DIR")]
    pub dirs: Vec<PathBuf>,
    /// Where report.md, report.csv, report.json and figures/ go.
    #[arg(long)]
    pub out: PathBuf,
    /// Report only this spec's cells (needed when a sweep folder also holds cells of an edited spec).
    #[arg(long)]
    pub spec: Option<PathBuf>,
    /// With --spec: only cells whose FIELD is VALUE, as `exid sweep --only`.
    #[arg(long, value_name = "FIELD=VALUE", requires = "spec")]
    pub only: Vec<String>,
}

pub fn run(args: ReportArgs, printer: &Printer) -> Result<()> {
    let (keys, scope) = match &args.spec {
        Some(spec) => {
            let sweep = crate::sweep::Sweep::load(spec, &crate::envs::Registry::load_default()?)?;
            let keys = crate::sweep::spec::filter(sweep.cells, &args.only)?.into_iter().map(|c| c.key).collect();
            (Some(keys), scope(spec, &args.only))
        }
        None => (None, String::new()),
    };
    crate::report::write(&args.dirs, &args.out, keys.as_ref(), &scope, "", printer)?;
    printer.result(format!("wrote {}", args.out.join("report.md").display()));
    Ok(())
}

/// The report's scope in words: "The cells of `SPEC` with env = A and algo = B or C." (a report
/// of part of a suite says which part on its first lines, not only in its command).
fn scope(spec: &std::path::Path, only: &[String]) -> String {
    let mut fields: Vec<(&str, Vec<&str>)> = Vec::new();
    for (field, value) in only.iter().filter_map(|o| o.split_once('=')) {
        match fields.iter_mut().find(|(f, _)| *f == field) {
            Some((_, values)) => values.push(value),
            None => fields.push((field, vec![value])),
        }
    }
    let spec = crate::paths::shown(spec);
    if fields.is_empty() {
        return format!("The cells of `{spec}`.");
    }
    let conditions: Vec<String> = fields
        .iter()
        .map(|(field, values)| match values.split_last() {
            Some((last, [])) => format!("{field} = {last}"),
            Some((last, rest)) => format!("{field} = {} or {last}", rest.join(", ")),
            None => String::new(),
        })
        .collect();
    format!("The cells of `{spec}` with {}.", conditions.join(" and "))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scope_names_the_spec_and_each_field_once() {
        let only = ["env=salespromotion-v0", "algo=sac", "algo=cql-sac", "algo=td3-bc"].map(String::from);
        assert_eq!(scope(std::path::Path::new("suites/continuous.toml"), &only), "The cells of `suites/continuous.toml` with env = salespromotion-v0 and algo = sac, cql-sac or td3-bc.");
        assert_eq!(scope(std::path::Path::new("suites/quick.toml"), &[]), "The cells of `suites/quick.toml`.");
    }
}
