"""What Foxglove's JSON-schema reader can read, as rules, for foxglove_client.py and
mcap_summary.py.

The Foxglove app and Lichtblick turn a channel's jsonschema into their message definitions with
`parseJsonSchema` (Lichtblick 1.28.1, packages/mcap-support/src/parseJsonSchema.ts; Foxglove's
app has the same reader), and refuse the whole channel ("Failed to parse channel schema", empty
panels) at the first field it cannot read. No package of that reader is published, so these
are its rules, written from reading it:

- the root, and every object field or array item of objects, has `"type": "object"`; its
  fields are its `properties`;
- a field with `oneOf` is read only if every alternative has a number `const`;
- otherwise a field's `type` is one string: `boolean`, `number`, `integer`, `object`,
  `string` (with no `contentEncoding` but `base64`) or `array`, whose `items` is one schema of
  `type` `boolean`, `number`, `integer`, `object` or `string` (no `contentEncoding`);
- everything else (a list of types, `null`, a missing `type`, a `const` or `enum` alone,
  `anyOf`) is refused. `$ref` is not followed: a field that has one is reported even when it
  also has a `type`, since the reader would miss what it refers to.
"""

SCALARS = ("boolean", "number", "integer")


def problems(schema):
    """Why the reader would refuse `schema` (a parsed JSON document): [] if it reads it."""
    out = []
    _object(schema, "<root>", out)
    return out


def _object(schema, path, out):
    if not isinstance(schema, dict) or schema.get("type") != "object":
        out.append(f"{path}: expected \"type\": \"object\", got {_type(schema)}")
        return
    for name, field in (schema.get("properties") or {}).items():
        _field(field, f"{path}.{name}", out)


def _field(field, path, out, item=False):
    """One field's schema, or (`item`) an array's `items`: no `oneOf`, arrays or
    `contentEncoding` there."""
    what = "item " if item else ""
    if not isinstance(field, dict):
        out.append(f"{path}: {what}not a schema object ({field!r})")
        return
    if "$ref" in field:
        out.append(f"{path}: $ref {field['$ref']!r} is not followed")
    if not item and isinstance(field.get("oneOf"), list):
        if not all(_number_const(a) for a in field["oneOf"]):
            out.append(f"{path}: oneOf alternatives must all have number consts")
        return
    t = field.get("type")
    if t in SCALARS:
        return
    if t == "string":
        encoding = field.get("contentEncoding")
        if encoding is not None and (item or encoding != "base64"):
            out.append(f"{path}: {what}contentEncoding {encoding!r}")
    elif t == "object":
        _object(field, path, out)
    elif t == "array" and not item:
        _field(field.get("items"), f"{path}[]", out, item=True)
    else:
        out.append(f"{path}: unsupported {what}type {_type(field)}")


def _number_const(alternative):
    c = alternative.get("const") if isinstance(alternative, dict) else None
    return isinstance(c, (int, float)) and not isinstance(c, bool)


def _type(schema):
    return repr(schema.get("type")) if isinstance(schema, dict) else repr(schema)
