//! The JSON schema of a sample as `Sample::to_json` prints it, for MCAP channels and the
//! Foxglove view.
//!
//! Foxglove (and Lichtblick) turn a channel's schema into message definitions with a reader
//! that takes a subset of JSON Schema and refuses the whole channel at the first field outside
//! it, leaving its panels empty: it does not follow `$ref`, takes one type string per field, a
//! `oneOf` only of number constants, and no field without a `type`. `MsgType::json_schema`
//! (schemars) uses all of these, so this module rewrites it into that subset: definitions
//! inlined, `null` dropped from type lists, string enums as `"type": "string"` with their
//! values in `enum` (which the reader ignores and validators check).
use msg::MsgType;
use serde_json::{json, Map, Value};

/// A draft 2020-12 schema of `Sample::to_json()` for samples whose body is `t`, within what
/// Foxglove's JSON-schema reader takes.
///
/// A number is `"number"` alone: `to_json` leaves out a field with no value (`None`), but a
/// non-finite float has no JSON form, so serde_json writes NaN inside an array as `null` and
/// `to_json` leaves a NaN field out. Such a sample no longer matches its schema, and Foxglove
/// shows the value as missing; a type list admitting `null` would make Foxglove refuse the
/// whole channel instead.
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
        props.insert(
            "type".into(),
            json!({ "type": "string", "const": t.name() }),
        );
    }
    if let Some(obj) = root.as_object_mut() {
        obj.insert("required".into(), json!(["header", "type", "body"]));
    }
    foxglove_subset(&mut root, &defs);
    root
}

/// Rewrites `v` and everything under it into Foxglove's subset: a `$ref` is replaced by the
/// definition it names (its own keys kept over the definition's; dressflow's types are not
/// recursive), `"null"` is dropped from a type list, and a `oneOf` of string alternatives
/// becomes one string with all their values.
fn foxglove_subset(v: &mut Value, defs: &Map<String, Value>) {
    match v {
        Value::Object(obj) => {
            let def = obj
                .get("$ref")
                .and_then(Value::as_str)
                .and_then(|r| r.strip_prefix("#/$defs/"))
                .and_then(|name| defs.get(name))
                .and_then(Value::as_object);
            if let Some(def) = def {
                obj.remove("$ref");
                for (k, d) in def {
                    obj.entry(k.clone()).or_insert_with(|| d.clone());
                }
            }
            if let Some(Value::Array(types)) = obj.get_mut("type") {
                types.retain(|t| t != "null");
                if let [one] = types.as_slice() {
                    let one = one.clone();
                    obj.insert("type".into(), one);
                }
            }
            if let Some(values) = obj.get("oneOf").and_then(string_values) {
                obj.remove("oneOf");
                obj.insert("type".into(), json!("string"));
                obj.insert("enum".into(), Value::Array(values));
            }
            obj.values_mut().for_each(|x| foxglove_subset(x, defs));
        }
        Value::Array(items) => items.iter_mut().for_each(|x| foxglove_subset(x, defs)),
        _ => {}
    }
}

/// The values a `oneOf` admits if all its alternatives are strings (`const` or `enum`), as
/// schemars writes an enum of unit variants some of which have doc comments.
fn string_values(one_of: &Value) -> Option<Vec<Value>> {
    let mut values = Vec::new();
    for alt in one_of.as_array()? {
        if alt.get("type")? != "string" {
            return None;
        }
        match (alt.get("const"), alt.get("enum").and_then(Value::as_array)) {
            (Some(c), None) => values.push(c.clone()),
            (None, Some(e)) => values.extend(e.iter().cloned()),
            _ => return None,
        }
    }
    Some(values)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// No `$ref` or `$defs` anywhere, and every `type` is one string.
    fn self_contained(v: &Value) {
        match v {
            Value::Object(obj) => {
                assert!(
                    obj.get("$ref").is_none() && obj.get("$defs").is_none(),
                    "{v}"
                );
                if let Some(t) = obj.get("type").filter(|t| !t.is_object()) {
                    assert!(t.is_string(), "{v}");
                }
                obj.values().for_each(self_contained);
            }
            Value::Array(items) => items.iter().for_each(self_contained),
            _ => {}
        }
    }

    #[test]
    fn schemas_are_self_contained_with_one_type_per_field() {
        for t in MsgType::ALL {
            let s = sample_json_schema(t);
            self_contained(&s);
            assert_eq!(
                s["properties"]["type"],
                json!({ "type": "string", "const": t.name() })
            );
        }
    }

    #[test]
    fn definitions_are_inlined_and_string_enums_are_strings() {
        let s = sample_json_schema(MsgType::SafetyStatus);
        let body = &s["properties"]["body"]["properties"];
        assert_eq!(body["state"]["type"], "string");
        assert_eq!(
            body["state"]["enum"],
            json!(["active", "stopped", "e_stop"])
        );
        let reasons = &body["reasons"]["items"];
        assert_eq!(reasons["type"], "string");
        assert!(reasons["enum"]
            .as_array()
            .unwrap()
            .contains(&json!("not_playing")));
        assert_eq!(body["input_stamp_ns"]["type"], "integer");
        let s = sample_json_schema(MsgType::JointCommand);
        let mode = &s["properties"]["body"]["properties"]["left"]["properties"]["mode"];
        assert_eq!(mode["type"], "string");
    }

    #[test]
    fn a_nullable_number_is_a_number() {
        let s = sample_json_schema(MsgType::WheelchairState);
        let body = &s["properties"]["body"]["properties"];
        assert_eq!(body["distance_to_robot_m"]["type"], "number");
        assert_eq!(body["speed_mps"]["type"], "number");
    }
}
