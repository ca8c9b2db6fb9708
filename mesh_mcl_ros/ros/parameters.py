"""Every :class:`~mesh_mcl_ros.config.Config` field as a ROS parameter (dotted names).

``filter.num_particles`` in a ``ros__parameters`` file (or nested ``filter: {num_particles:}``,
which ROS flattens to the same name) sets ``Config.filter.num_particles``. Parameters are
declared with dynamic typing and checked by :meth:`Config.set`, so ``1`` for a float is
accepted and a wrong type is refused with a :class:`ConfigError` naming the parameter. Values
ROS cannot hold (nested lists such as ``model.sa_mlps``) are declared as YAML strings.
"""

from __future__ import annotations

import array
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
import yaml

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import ConfigError


def _is_nested(value: Any) -> bool:
    return isinstance(value, list) and any(isinstance(v, (list, dict)) for v in value)


def _to_ros(value: Any) -> Any:
    return yaml.safe_dump(value, default_flow_style=True).strip() if _is_nested(value) \
        else value


def _from_ros(name: str, value: Any, default: Any) -> Any:
    if isinstance(value, array.array):
        value = list(value)
    if _is_nested(default) and isinstance(value, str):
        try:
            return yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise ConfigError(f'parameter {name}: {value!r} is not valid YAML ({exc})') from None
    return value


def declare_config(node: Node, defaults: Config | None = None) -> Config:
    """Declare every config field on ``node`` and return the resolved :class:`Config`.

    Raises:
        ConfigError: a parameter has a wrong type or value (the message names it).
    """
    defaults = defaults if defaults is not None else Config()
    flat = defaults.flat()
    for name, value in flat.items():
        section = name.split('.', 1)[0]
        descriptor = ParameterDescriptor(
            description=f'mesh_mcl_ros.config {section} section'
                        + (' (YAML string)' if _is_nested(value) else ''),
            dynamic_typing=True)
        if not node.has_parameter(name):
            node.declare_parameter(name, _to_ros(value), descriptor)
    cfg = Config()
    for name, default in flat.items():
        value = node.get_parameter(name).value
        if value is None:
            raise ConfigError(f'parameter {name} is unset; give it a value (default {default!r})')
        cfg.set(name, _from_ros(name, value, default))
    return cfg
