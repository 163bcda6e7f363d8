//! `psicert keys`: every config key with its default, allowed values and meaning.

use psicert::scenario::KEYS;
use psicert::Scenario;

/// The table `psicert keys` prints.
pub(crate) fn keys() -> String {
    let defaults = serde_json::to_value(Scenario::default()).expect("a scenario serialises");
    let mut out = format!("{:<22} {:<12} {:<50} {}\n", "key", "default", "allowed", "meaning");
    for k in KEYS {
        let d = match &defaults[k.key] {
            serde_json::Value::String(s) => format!("\"{s}\""),
            v => v.to_string(),
        };
        out.push_str(&format!("{:<22} {:<12} {:<50} {}\n", k.key, d, k.allowed, k.meaning));
    }
    out
}
