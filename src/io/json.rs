//! JSON into typed settings with the offending key in every message.
//!
//! serde_json names the line and column of a wrong value but not its key
//! ("invalid type: string \"fast\", expected f64 at line 7 column 20"); in a scene with
//! several `radius` keys that leaves the user counting lines. These wrappers track the path
//! while deserialising, so the same error reads
//! "obstacles[1].radius: invalid type: string \"fast\", expected f64 at line 7 column 20".

use serde::de::DeserializeOwned;

use super::error::one_line;

/// The message of a failed deserialisation, prefixed by the key path when there is one, on
/// one line: a key is quoted as the file spells it, and JSON escapes (`"a\rb"`, `"\u2028"`)
/// would otherwise put line breaks into the message.
fn with_path(path: &serde_path_to_error::Path, e: &serde_json::Error) -> String {
    let p = path.to_string();
    if p.is_empty() || p == "." {
        one_line(e)
    } else {
        one_line(&format!("{p}: {e}"))
    }
}

/// Parse `text` as `T`. On failure: the error's category (syntax errors have no key) and
/// a one-line message that names the key path, line and column.
pub fn from_str<T: DeserializeOwned>(
    text: &str,
) -> Result<T, (serde_json::error::Category, String)> {
    let de = &mut serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let msg = with_path(e.path(), e.inner());
        (e.inner().classify(), msg)
    })
}

/// Convert an already parsed value to `T`, naming the key path of a bad field.
pub fn from_value<T: DeserializeOwned>(v: serde_json::Value) -> Result<T, String> {
    serde_path_to_error::deserialize(v).map_err(|e| with_path(e.path(), e.inner()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Inner {
        radius: f64,
    }
    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Outer {
        obstacles: Vec<Inner>,
        dt: f64,
    }

    #[test]
    fn wrong_type_names_the_key_path_and_position() {
        let text = "{\"dt\": 0.1,\n \"obstacles\": [{\"radius\": 1}, {\"radius\": \"big\"}]}";
        let (cat, msg) = from_str::<Outer>(text).unwrap_err();
        assert_eq!(cat, serde_json::error::Category::Data);
        assert!(
            msg.starts_with("obstacles[1].radius: invalid type"),
            "{msg}"
        );
        assert!(msg.contains("line 2"), "{msg}");
        let v: serde_json::Value = serde_json::from_str(text).unwrap();
        let msg = from_value::<Outer>(v).unwrap_err();
        assert!(msg.starts_with("obstacles[1].radius: "), "{msg}");
    }

    /// Found by fuzzing (smoke_scene, gaze_track): an unknown key spelled with JSON escapes
    /// put its line breaks into the message.
    #[test]
    fn keys_with_escaped_line_breaks_give_one_line_messages() {
        for key in [
            r"bound\ry",
            r"a\nb",
            r"\fo",
            r"x\u2028y",
            r"x\u0085y",
            r"x\u000by",
        ] {
            let text = format!("{{\"dt\": 0.1, \"obstacles\": [{{\"{key}\": 1}}]}}");
            let (cat, msg) = from_str::<Outer>(&text).unwrap_err();
            assert_eq!(cat, serde_json::error::Category::Data, "{msg}");
            assert!(
                !msg.contains(|c: char| c.is_control() || c == '\u{2028}'),
                "{msg:?}"
            );
            assert!(msg.starts_with("obstacles[0]."), "{msg}");
            assert!(msg.contains("unknown field"), "{msg}");
            let v: serde_json::Value = serde_json::from_str(&text).unwrap();
            let msg = from_value::<Outer>(v).unwrap_err();
            assert!(
                !msg.contains(|c: char| c.is_control() || c == '\u{2028}'),
                "{msg:?}"
            );
        }
    }

    #[test]
    fn syntax_errors_keep_line_and_column_and_top_level_errors_have_no_prefix() {
        let (cat, msg) = from_str::<Outer>("{\"dt\": ,}").unwrap_err();
        assert_eq!(cat, serde_json::error::Category::Syntax);
        assert!(msg.contains("line 1 column"), "{msg}");
        let (_, msg) = from_str::<Outer>("\"x\"").unwrap_err();
        assert!(msg.starts_with("invalid type"), "{msg}");
    }
}
