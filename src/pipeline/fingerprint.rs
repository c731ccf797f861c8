//! Run fingerprints: what a run's results depend on — the resolved solver parameters, the
//! identity of its input (sizes and content hashes, never a path as typed) and the iterfx
//! version — as ordered `key → value` pairs, so that a refused resume can name the first
//! parameter that differs. The output path is never part of it: a checkpoint copied to
//! another chunk's directory, or a directory spelled another way, is the same run.

use serde_json::Value;
use std::collections::BTreeMap;

pub use crate::io::hash::fnv1a;

/// Flattened `key → compact JSON value` pairs (objects become dotted keys; arrays stay whole).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Fingerprint(pub BTreeMap<String, String>);

fn flatten(prefix: &str, v: &Value, out: &mut BTreeMap<String, String>) {
    match v {
        Value::Object(m) if !m.is_empty() => {
            for (k, x) in m {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&key, x, out);
            }
        }
        _ => {
            out.insert(prefix.to_string(), v.to_string());
        }
    }
}

impl Fingerprint {
    /// The fingerprint of a `kind` run (`"upres"`, …) with these resolved parameters and
    /// this input identity.
    pub fn new(kind: &str, params: &Value, input: &Value) -> Self {
        let mut m = BTreeMap::new();
        flatten("", params, &mut m);
        flatten("input", input, &mut m);
        m.insert("iterfx.kind".into(), Value::from(kind).to_string());
        m.insert(
            "iterfx.version".into(),
            Value::from(super::report::VERSION).to_string(),
        );
        Fingerprint(m)
    }

    /// As stored in checkpoints and stamps: one JSON object.
    pub fn to_text(&self) -> String {
        let m: serde_json::Map<String, Value> = self
            .0
            .iter()
            .map(|(k, v)| (k.clone(), Value::String(v.clone())))
            .collect();
        Value::Object(m).to_string()
    }

    pub fn from_text(s: &str) -> Result<Self, String> {
        let v: Value = serde_json::from_str(s).map_err(|e| format!("bad fingerprint: {e}"))?;
        let m = v.as_object().ok_or("bad fingerprint: not an object")?;
        let mut out = BTreeMap::new();
        for (k, v) in m {
            let s = v.as_str().ok_or("bad fingerprint: a value is not text")?;
            out.insert(k.clone(), s.to_string());
        }
        Ok(Fingerprint(out))
    }

    /// The first key (in key order) whose value differs, as `key: old → new`; `None` when
    /// equal. `self` is the stored (old) fingerprint.
    pub fn first_difference(&self, new: &Fingerprint) -> Option<String> {
        let keys: std::collections::BTreeSet<&String> = self.0.keys().chain(new.0.keys()).collect();
        keys.into_iter().find_map(|k| {
            let (a, b) = (self.0.get(k), new.0.get(k));
            (a != b).then(|| {
                format!(
                    "{k}: {} → {}",
                    a.map_or("(absent)", String::as_str),
                    b.map_or("(absent)", String::as_str)
                )
            })
        })
    }

    pub fn hash(&self) -> u64 {
        fnv1a(self.to_text().as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn differences_name_the_first_changed_key_and_text_round_trips() {
        let a = Fingerprint::new(
            "upres",
            &json!({"iterations": 5, "band": {"psi": true}, "walls": [0, 1]}),
            &json!({"size": 10, "fnv": "ab"}),
        );
        assert_eq!(Fingerprint::from_text(&a.to_text()).unwrap(), a);
        assert_eq!(a.first_difference(&a), None);
        let b = Fingerprint::new(
            "upres",
            &json!({"iterations": 6, "band": {"psi": false}, "walls": [0, 1]}),
            &json!({"size": 10, "fnv": "ab"}),
        );
        // "band.psi" sorts before "iterations".
        assert_eq!(a.first_difference(&b).unwrap(), "band.psi: true → false");
        let c = Fingerprint::new(
            "upres",
            &json!({"iterations": 5, "band": {"psi": true}, "walls": [0, 1]}),
            &json!({"size": 11, "fnv": "ab"}),
        );
        assert_eq!(a.first_difference(&c).unwrap(), "input.size: 10 → 11");
        let d = Fingerprint::new("smoke", &json!({}), &json!({}));
        assert!(a.first_difference(&d).is_some());
        assert_ne!(a.hash(), b.hash());
        assert!(Fingerprint::from_text("[1]").is_err());
    }
}
