"""The job file's YAML loader: yaml.SafeLoader made strict, so a hostile or mistyped file is refused at its line
and column instead of expanding, nesting or converting without bound."""

from __future__ import annotations

from typing import Any

import yaml

MAX_DEPTH = 32  # nesting levels; a job needs 4, and deeper would run into Python's recursion limit
MAX_INT_DIGITS = 30  # any number a job needs has fewer; Python refuses to convert over 4300


class StrictLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses duplicate keys, aliases (anchors that may expand hugely), complex keys,
    nesting over MAX_DEPTH levels and integers over MAX_INT_DIGITS digits, each at its line and column."""

    depth = 0

    def compose_node(self, parent, index):  # noqa: D401 - yaml API
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.constructor.ConstructorError(
                None, None, "aliases (*name) are not allowed in a job file", event.start_mark
            )
        if self.depth >= MAX_DEPTH:
            raise yaml.composer.ComposerError(None, None, f"nested deeper than {MAX_DEPTH} levels", self.peek_event().start_mark)
        self.depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self.depth -= 1

    def construct_mapping(self, node, deep=False):
        seen: dict[Any, Any] = {}
        for key_node, _ in node.value:
            if not isinstance(key_node, yaml.ScalarNode):
                raise yaml.constructor.ConstructorError(
                    None, None, "a key must be a plain value, not a list or mapping ('? ...' keys are not allowed)", key_node.start_mark
                )
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r}", key_node.start_mark
                )
            seen[key] = True
        return super().construct_mapping(node, deep=deep)

    def construct_yaml_int(self, node):
        digits = sum(ch.isdigit() for ch in str(node.value))
        if digits > MAX_INT_DIGITS:
            raise yaml.constructor.ConstructorError(
                None, None, f"integer of {digits} digits is too large (at most {MAX_INT_DIGITS})", node.start_mark
            )
        return super().construct_yaml_int(node)


StrictLoader.add_constructor("tag:yaml.org,2002:int", StrictLoader.construct_yaml_int)
