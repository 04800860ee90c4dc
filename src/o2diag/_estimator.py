"""scikit-learn's parameter protocol, shared by every o2diag estimator: ``__init__`` stores
hyper-parameters only; ``get_params`` / ``set_params`` read and set them; unknown names are
refused."""

from __future__ import annotations

import inspect
from typing import Any

from o2diag.exceptions import ParameterError

__all__ = ["ParamsMixin"]


class ParamsMixin:
    """get_params / set_params / repr from the constructor's signature."""

    @classmethod
    def _param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        return [p for p in sig.parameters if p != "self"]

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """Constructor parameters (scikit-learn convention).

        Parameters
        ----------
        deep : bool
            Unused (no nested estimators); kept for scikit-learn compatibility.
        """
        return {name: getattr(self, name) for name in self._param_names()}

    def set_params(self, **params: Any) -> Any:
        """Set constructor parameters (scikit-learn convention); unknown names are refused.

        Parameters
        ----------
        params : dict
            Parameter names and values.
        """
        valid = set(self._param_names())
        for name, value in params.items():
            if name not in valid:
                raise ParameterError(f"{type(self).__name__} has no parameter {name!r}; "
                                     f"valid: {sorted(valid)}")
            setattr(self, name, value)
        return self

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"
