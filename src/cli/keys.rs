//! `psicert keys`: every config key with its default, allowed values and meaning, as a text
//! table or as the Markdown table of docs/guide.md (which a test holds equal to it).

use clap::Args;
use psicert::Scenario;

#[derive(Args, Debug)]
pub(crate) struct KeysArgs {
    /// Print the Markdown table docs/guide.md holds.
    #[arg(long)]
    pub(crate) markdown: bool,
}

/// The table `psicert keys` prints.
pub(crate) fn keys(args: &KeysArgs) -> String {
    let defaults = Scenario::default();
    let mut out = if args.markdown {
        "| key | default | allowed | meaning |\n|---|---|---|---|\n".to_string()
    } else {
        format!("{:<22} {:<12} {:<50} {}\n", "key", "default", "allowed", "meaning")
    };
    for (k, d) in defaults.key_values() {
        out.push_str(&if args.markdown {
            let cell = |s: &str| s.replace('|', "\\|");
            format!("| {} | {} | {} | {} |\n", k.key, cell(&d), cell(k.allowed), cell(k.meaning))
        } else {
            format!("{:<22} {:<12} {:<50} {}\n", k.key, d, k.allowed, k.meaning)
        });
    }
    if !args.markdown {
        out.push_str("a scene's tables follow the keys in a config file: [arena] (x, y, z = [lo, hi]), [[agent]] (start, goal, radius), [[obstacle]] (center, radius); docs/guide.md, \"Scenes\"\n");
    }
    out
}
