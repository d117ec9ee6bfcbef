//! The JSON schema of a sample as `Sample::to_json` prints it, for MCAP channels.
//!
//! `MsgType::json_schema` nests each part's `$defs` under its property, where `#/$defs/...`
//! references no longer resolve (they are relative to the document root), and it omits the
//! `type` field that `to_json` adds. Foxglove and `jsonschema` need a self-contained document
//! that matches the JSON exactly, so the definitions are hoisted here.
use msg::MsgType;
use serde_json::{json, Map, Value};

/// A draft 2020-12 schema of `Sample::to_json()` for samples whose body is `t`.
///
/// Non-finite floats are written by serde_json as `null`, so every number also admits `null`
/// (a NaN joint angle is a fact worth recording, and it must still validate).
pub fn sample_json_schema(t: MsgType) -> Value {
    let mut root = t.json_schema();
    let mut defs = Map::new();
    if let Some(props) = root.get_mut("properties").and_then(Value::as_object_mut) {
        for part in props.values_mut() {
            if let Some(obj) = part.as_object_mut() {
                obj.remove("$schema");
                if let Some(Value::Object(d)) = obj.remove("$defs") {
                    defs.extend(d);
                }
            }
        }
        props.insert("type".into(), json!({ "const": t.name() }));
    }
    if let Some(obj) = root.as_object_mut() {
        if !defs.is_empty() {
            obj.insert("$defs".into(), Value::Object(defs));
        }
        obj.insert("required".into(), json!(["header", "type", "body"]));
    }
    allow_null_numbers(&mut root);
    root
}

/// Rewrites `"type": "number"` (alone or in a list) to also allow `null`.
fn allow_null_numbers(v: &mut Value) {
    match v {
        Value::Object(obj) => {
            match obj.get_mut("type") {
                Some(ty @ Value::String(_)) if ty == "number" => *ty = json!(["number", "null"]),
                Some(Value::Array(types))
                    if types.iter().any(|t| t == "number")
                        && !types.iter().any(|t| t == "null") =>
                {
                    types.push(json!("null"))
                }
                _ => {}
            }
            obj.values_mut().for_each(allow_null_numbers);
        }
        Value::Array(items) => items.iter_mut().for_each(allow_null_numbers),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every `$ref` must point at a definition of the same document.
    fn refs_resolve(root: &Value, v: &Value) {
        match v {
            Value::Object(obj) => {
                if let Some(Value::String(r)) = obj.get("$ref") {
                    let name = r.strip_prefix("#/$defs/").expect("local ref");
                    assert!(root["$defs"].get(name).is_some(), "{r} does not resolve");
                }
                obj.values().for_each(|x| refs_resolve(root, x));
            }
            Value::Array(items) => items.iter().for_each(|x| refs_resolve(root, x)),
            _ => {}
        }
    }

    #[test]
    fn refs_are_local_and_type_is_a_property() {
        for t in MsgType::ALL {
            let s = sample_json_schema(t);
            refs_resolve(&s, &s);
            assert_eq!(s["properties"]["type"]["const"], t.name());
            assert!(s["properties"]["body"].get("$defs").is_none());
        }
    }

    #[test]
    fn numbers_admit_null() {
        let s = sample_json_schema(MsgType::Clock);
        assert_eq!(
            s["properties"]["body"]["properties"]["speed"]["type"],
            json!(["number", "null"])
        );
    }
}
