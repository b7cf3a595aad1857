"""What Drake's YAML reader takes silently: a key given twice in one mapping.

`check_yaml_mapping(text, source)` parses the text with PyYAML's safe composer (nodes only,
no objects are built, no tags are run) and raises `YamlError` naming the source, the
dotted key and both lines when a mapping repeats a key; also when the text is not YAML or
its top level is not a mapping.
"""

from __future__ import annotations


class YamlError(ValueError):
    """A YAML text that is malformed, not a mapping, or repeats a key (the message says)."""


def check_yaml_mapping(text: str, source: str) -> None:
    """YamlError unless `text` is a YAML mapping with no key repeated in any mapping."""
    import yaml

    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as e:
        raise YamlError(f"{source} is not valid YAML: {e}") from None
    if root is None:
        raise YamlError(f"{source} is empty")
    if not isinstance(root, yaml.MappingNode):
        raise YamlError(f"{source}: top level must be a mapping of keys")
    _check_node(root, source, "")


def _check_node(node, source: str, prefix: str) -> None:
    import yaml

    if isinstance(node, yaml.MappingNode):
        seen: dict[str, int] = {}
        for key, value in node.value:
            name = str(key.value) if isinstance(key, yaml.ScalarNode) else repr(key.value)
            line = key.start_mark.line + 1
            if name in seen:
                raise YamlError(f"{source}:{line}: duplicate key '{prefix}{name}' (first given "
                                f"on line {seen[name]}); give each key once")
            seen[name] = line
            _check_node(value, source, f"{prefix}{name}.")
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _check_node(item, source, f"{prefix[:-1]}[{i}]." if prefix else f"[{i}].")
