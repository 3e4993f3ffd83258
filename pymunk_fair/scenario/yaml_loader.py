"""A hardened YAML reader for scenario files, which are input from strangers.

:func:`parse_yaml` reads with a ``yaml.SafeLoader`` subclass that also refuses duplicate keys,
alias bombs and deep nesting, and turns every YAML error into one :class:`ScenarioError` line
with its position.
"""

from __future__ import annotations

from typing import Any

import yaml

from .errors import ScenarioError

__all__ = ["MAX_ALIASES", "MAX_DEPTH", "MAX_FILE_BYTES", "MAX_NODES", "ScenarioLoader", "parse_yaml"]


#: Limits on what a scenario file may hold: it is input from a stranger, and each limit keeps
#: a small file from taking minutes or gigabytes (a YAML alias bomb, nesting that overflows
#: the stack) before it fails.
MAX_FILE_BYTES = 1_000_000
MAX_ALIASES = 100
MAX_DEPTH = 50
MAX_NODES = 200_000  # YAML nodes once every alias is expanded


class ScenarioLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses duplicate keys, more than MAX_ALIASES aliases and nesting
    deeper than MAX_DEPTH, each as a YAML error with its position."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._aliases = 0
        self._depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            self._aliases += 1
            if self._aliases > MAX_ALIASES:
                raise yaml.composer.ComposerError(
                    None, None, f"more than {MAX_ALIASES} aliases (*name)",
                    self.peek_event().start_mark)
        elif self.check_event(yaml.MappingStartEvent, yaml.SequenceStartEvent):
            if self._depth >= MAX_DEPTH:
                raise yaml.composer.ComposerError(
                    None, None, f"nested deeper than {MAX_DEPTH} levels",
                    self.peek_event().start_mark)
            self._depth += 1
            try:
                return super().compose_node(parent, index)
            finally:
                self._depth -= 1
        return super().compose_node(parent, index)

    def get_single_data(self) -> Any:
        node = self.get_single_node()
        if node is None:
            return None
        sizes: dict[int, int] = {}

        def expanded(n: Any) -> int:  # nodes after alias expansion, each shared node once
            if id(n) not in sizes:
                sizes[id(n)] = 1  # a cycle counts once instead of forever
                if isinstance(n, yaml.MappingNode):
                    total = 1 + sum(expanded(k) + expanded(v) for k, v in n.value)
                elif isinstance(n, yaml.SequenceNode):
                    total = 1 + sum(expanded(v) for v in n.value)
                else:
                    total = 1
                sizes[id(n)] = min(total, MAX_NODES + 1)
            return sizes[id(n)]

        if expanded(node) > MAX_NODES:
            raise yaml.composer.ComposerError(
                None, None, f"more than {MAX_NODES:,} values once its aliases are expanded",
                node.start_mark)
        return self.construct_document(node)

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            try:
                duplicate = key in seen
                seen.add(key)
            except TypeError:  # an unhashable key: the base class reports it
                break
            if duplicate:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {str(key)[:40]!r}", key_node.start_mark)
        return super().construct_mapping(node, deep)


def parse_yaml(text: str, label: str) -> dict[str, Any]:
    """The top-level mapping of the YAML ``text`` ({} for an empty file); anything else, or any
    YAML error, is a one-line ScenarioError starting with ``label``."""
    try:
        data = yaml.load(text, Loader=ScenarioLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        kind = ("YAML syntax error" if isinstance(exc, (yaml.scanner.ScannerError,
                                                        yaml.parser.ParserError)) else "YAML")
        raise ScenarioError(f"{label}: {where}{kind}: {problem}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ScenarioError(
            f"{label}: top level: expected a mapping of blocks, got {type(data).__name__}"
        )
    return data
