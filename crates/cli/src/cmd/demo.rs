//! `adanav demo`: the main AdaNav study at a reduced but honest size with the committed
//! embedded model and UAR blocks (dataset, tau0 calibration, the seven variants of the
//! paper's Table 5 on val_unseen, and the report with plots and an episode GIF;
//! `--retrain` trains the blocks). Every stage resumes from what it left: Ctrl-C, then
//! `--resume`. The stages are `crate::study::main_table`.

use std::path::PathBuf;

use crate::study::main_table::{run_main, write_main_report};
use crate::study::{read_config, Study, StudyOverrides};

/// Arguments of `adanav demo`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Study config (TOML; omitted keys take their defaults; see configs/demo.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Study / report directory.
    #[arg(long, default_value = "runs/demo")]
    pub out: PathBuf,
    /// Continue the study in --out.
    #[arg(long)]
    pub resume: bool,
    /// val_unseen episodes evaluated (overrides the config).
    #[arg(long = "eval-episodes")]
    pub eval_episodes: Option<usize>,
    #[command(flatten)]
    pub overrides: StudyOverrides,
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut cfg = read_config(args.config.as_deref())?;
    if let Some(n) = args.eval_episodes {
        cfg.eval_episodes = n;
    }
    args.overrides.apply(&mut cfg);
    let mut study = Study::open(&args.out, cfg, args.resume)?;
    let main = run_main(&mut study)?;
    write_main_report(&mut study, &main)?;
    println!(
        "report: {} ({:.0} s in this call)",
        study.dir.join("results.md").display(),
        study.elapsed()
    );
    Ok(())
}
