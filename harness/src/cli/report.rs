//! `exid report`: tables and figures of a sweep folder's finished cells.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::printer::Printer;

#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The sweep folder (made by `exid sweep SPEC --out DIR`, locally or by a scheduler).
    pub dir: PathBuf,
    /// Where report.md, report.csv, report.json and figures/ go.
    #[arg(long)]
    pub out: PathBuf,
    /// Report only this spec's cells (needed when DIR also holds cells of an edited spec).
    #[arg(long)]
    pub spec: Option<PathBuf>,
    /// With --spec: only cells whose FIELD is VALUE, as `exid sweep --only`.
    #[arg(long, value_name = "FIELD=VALUE", requires = "spec")]
    pub only: Vec<String>,
}

pub fn run(args: ReportArgs, printer: &Printer) -> Result<()> {
    let keys = match &args.spec {
        Some(spec) => {
            let sweep = crate::sweep::Sweep::load(spec, &crate::envs::Registry::load_default()?)?;
            Some(crate::sweep::spec::filter(sweep.cells, &args.only)?.into_iter().map(|c| c.key).collect())
        }
        None => None,
    };
    crate::report::write(&args.dir, &args.out, keys.as_ref(), "", printer)?;
    printer.result(format!("wrote {}", args.out.join("report.md").display()));
    Ok(())
}
