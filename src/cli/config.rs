//! Parameter resolution: `Params::default()`, then `--config FILE`, then the flags.
//! JSON keys are the flag names (snake_case); unknown keys are an error naming the key.

use crate::pipeline::usage;
use serde::de::DeserializeOwned;
use serde::Serialize;
use serde_json::Value;
use std::path::Path;

fn merge(base: &mut Value, over: Value) {
    if let (Value::Object(b), Value::Object(o)) = (base, over) {
        for (k, v) in o {
            b.insert(k, v);
        }
    }
}

/// Resolve the solver parameters `P`, the subcommand's output fields `O` and the shared run
/// fields from their defaults, an optional config file and the flags (`flags` serialises
/// only the options that were given). `P` gets every key the other two do not know, so an
/// unknown key is an error naming it.
pub fn resolve_split<P, O>(
    config: Option<&Path>,
    flags: &impl Serialize,
) -> anyhow::Result<(P, O, super::run_flags::RunFields)>
where
    P: DeserializeOwned + Serialize + Default,
    O: DeserializeOwned + Serialize + Default,
{
    let merged = merged_value(
        super::run_flags::merged_defaults::<P, O>(),
        config,
        flags,
        |v| super::run_flags::split_config::<P, O>(v).map(|_| ()),
    )?;
    super::run_flags::split_config(merged)
}

/// Resolve parameters of type `P` from defaults, an optional config file and the flags
/// (`flags` serialises only the options that were given).
pub fn resolve<P>(config: Option<&Path>, flags: &impl Serialize) -> anyhow::Result<P>
where
    P: DeserializeOwned + Serialize + Default,
{
    let merged = merged_value(
        serde_json::to_value(P::default()).expect("params serialise"),
        config,
        flags,
        |v| {
            crate::io::json::from_value::<P>(v)
                .map(|_| ())
                .map_err(usage)
        },
    )?;
    serde_json::from_value(merged).map_err(|e| usage(format!("parameters: {e}")))
}

/// Defaults, then the config file (checked by `check` with the file's name in the message),
/// then the flags.
fn merged_value(
    mut merged: Value,
    config: Option<&Path>,
    flags: &impl Serialize,
    check: impl Fn(Value) -> anyhow::Result<()>,
) -> anyhow::Result<Value> {
    if let Some(path) = config {
        let text = std::fs::read_to_string(path).map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => {
                usage(format!("{}: config file not found", path.display()))
            }
            _ => usage(format!("{}: cannot read config: {e}", path.display())),
        })?;
        let v: Value = serde_json::from_str(&text)
            .map_err(|e| usage(format!("{}: invalid JSON: {e}", path.display())))?;
        if !v.is_object() {
            return Err(usage(format!(
                "{}: a config file must be a JSON object",
                path.display()
            )));
        }
        // Checks unknown keys and types with the file's own name in the message.
        let mut alone = merged.clone();
        merge(&mut alone, v.clone());
        check(alone).map_err(|e| {
            let m = super::one_line(&e);
            usage(format!(
                "{}: {}",
                path.display(),
                m.strip_prefix("parameters: ").unwrap_or(&m)
            ))
        })?;
        merge(&mut merged, v);
    }
    let flags = serde_json::to_value(flags).expect("flags serialise");
    refuse_non_finite(&flags)?;
    merge(&mut merged, flags);
    Ok(merged)
}

/// Flags serialise only when given, so a `null` among them is a number JSON cannot hold:
/// NaN or ±inf (`--lambda-c nan`). Refused by name instead of read as "not given".
fn refuse_non_finite(flags: &Value) -> anyhow::Result<()> {
    fn has_null(v: &Value) -> bool {
        match v {
            Value::Null => true,
            Value::Array(a) => a.iter().any(has_null),
            Value::Object(o) => o.values().any(has_null),
            _ => false,
        }
    }
    if let Value::Object(o) = flags {
        for (k, v) in o {
            if has_null(v) {
                return Err(usage(format!(
                    "--{}: not a finite number",
                    k.replace('_', "-")
                )));
            }
        }
    }
    Ok(())
}
