//! The JSON Schema of each JSON channel, made from the same `ToSchema` derivations as the
//! OpenAPI document, so that a file's schemas cannot drift from its messages.

use utoipa::ToSchema;

/// `T`'s JSON Schema, the types it refers to under `$defs`.
pub fn json_schema<T: ToSchema>() -> Vec<u8> {
    let mut defs = Vec::new();
    T::schemas(&mut defs);
    let mut schema = serde_json::to_value(T::schema()).unwrap_or_default();
    let mut definitions = serde_json::Map::new();
    for (name, def) in defs {
        definitions.insert(name, serde_json::to_value(def).unwrap_or_default());
    }
    if let serde_json::Value::Object(root) = &mut schema {
        root.insert(
            "$schema".into(),
            "https://json-schema.org/draft/2020-12/schema".into(),
        );
        root.insert("title".into(), T::name().into_owned().into());
        if !definitions.is_empty() {
            root.insert("$defs".into(), definitions.into());
        }
    }
    rewrite_refs(&mut schema);
    serde_json::to_vec(&schema).unwrap_or_default()
}

/// OpenAPI's `#/components/schemas/X` becomes `#/$defs/X`.
fn rewrite_refs(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(map) => {
            for (key, value) in map.iter_mut() {
                match value {
                    serde_json::Value::String(s) if key == "$ref" => {
                        if let Some(name) = s.strip_prefix("#/components/schemas/") {
                            *s = format!("#/$defs/{name}");
                        }
                    }
                    _ => rewrite_refs(value),
                }
            }
        }
        serde_json::Value::Array(items) => items.iter_mut().for_each(rewrite_refs),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refs(v: &serde_json::Value, out: &mut Vec<String>) {
        match v {
            serde_json::Value::Object(map) => {
                for (k, x) in map {
                    match x {
                        serde_json::Value::String(s) if k == "$ref" => out.push(s.clone()),
                        _ => refs(x, out),
                    }
                }
            }
            serde_json::Value::Array(items) => items.iter().for_each(|x| refs(x, out)),
            _ => {}
        }
    }

    #[test]
    fn every_reference_resolves_inside_the_schema() {
        for bytes in [
            json_schema::<proto::StepResult>(),
            json_schema::<proto::SessionConfig>(),
            json_schema::<proto::Measurement>(),
        ] {
            let schema: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
            let mut found = Vec::new();
            refs(&schema, &mut found);
            for r in &found {
                let name = r.strip_prefix("#/$defs/").expect("a local reference");
                assert!(
                    schema["$defs"].get(name).is_some(),
                    "{r} in {}",
                    schema["title"]
                );
            }
            assert!(schema["properties"].is_object(), "{schema}");
        }
        let result: serde_json::Value =
            serde_json::from_slice(&json_schema::<proto::StepResult>()).unwrap();
        assert!(result["properties"]["twist"].is_object());
        assert!(result["$defs"]["Twist"]["properties"]["linear"].is_object());
    }
}
