"""The input keys of this package's losses, read from their ``tensor_keys`` as TorchRL's losses do."""

from __future__ import annotations

from tensordict.utils import NestedKey
from torchrl.objectives import LossModule


class KeyedLoss(LossModule):
    """A ``LossModule`` whose ``in_keys`` are built from its ``tensor_keys`` on first use and again after
    every ``set_keys`` (which calls ``_forward_value_estimator_keys``); subclasses say which in
    :meth:`_set_in_keys`. None of the losses has a value estimator, so nothing else is forwarded."""

    _in_keys: list[NestedKey] | None = None

    def _set_in_keys(self) -> None:
        raise NotImplementedError

    @property
    def in_keys(self) -> list[NestedKey]:
        if self._in_keys is None:
            self._set_in_keys()
        return self._in_keys

    @in_keys.setter
    def in_keys(self, values: list[NestedKey]) -> None:
        self._in_keys = values

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        self._set_in_keys()
