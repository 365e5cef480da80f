//! `cargo xtask mot-info`: a generator preset's widths and parameter counts.

use mot_generator::config::MotConfig;

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Preset: tiny, small, paper, or all.
    #[arg(long, default_value = "all")]
    preset: String,
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    let names: Vec<&str> =
        if args.preset == "all" { vec!["tiny", "small", "paper"] } else { vec![args.preset.as_str()] };
    println!(
        "| preset | video D/ffn | tactile D/ffn | action D/ffn | layers | heads x dim | text | video | tactile + history | action | total |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for name in names {
        let c = MotConfig::preset(name)
            .ok_or_else(|| anyhow::anyhow!("--preset `{name}`: expected tiny, small, paper or all"))?;
        let p = c.param_counts();
        let m = |n: usize| format!("{:.2} M", n as f64 / 1e6);
        let t = c.tactile.map_or("-".into(), |t| format!("{}/{}", t.hidden, t.ffn));
        println!(
            "| {name} | {}/{} | {t} | {}/{} | {} | {} x {} | {} | {} | {} | {} | {} |",
            c.video.hidden,
            c.video.ffn,
            c.action.hidden,
            c.action.ffn,
            c.layers,
            c.heads,
            c.head_dim,
            c.text_dim,
            m(p.video),
            m(p.tactile),
            m(p.action),
            m(p.total())
        );
    }
    Ok(())
}
