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
}

pub fn run(args: ReportArgs, printer: &Printer) -> Result<()> {
    crate::report::write(&args.dir, &args.out, "", printer)?;
    printer.result(format!("wrote {}", args.out.join("report.md").display()));
    Ok(())
}
