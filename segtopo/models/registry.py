"""The name registry of the models, ``MODELS``, and :func:`make_model`.

Imports: the ground floor (``segtopo._validate``) and the family modules of
``segtopo.models``; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

from segtopo._validate import InputError, check_choice, check_unknown_keys
from segtopo.models.base import Model
from segtopo.models.gibson import Gibson
from segtopo.models.proliferation import Proliferation
from segtopo.models.proliferation_t1 import ProliferationT1
from segtopo.models.t1 import T1

MODELS = {
    "proliferation": Proliferation,
    "gibson": Gibson,
    "t1": T1,
    "proliferation_t1": ProliferationT1,
}
"""The model registry: name -> class."""


def make_model(name, *, classes=(4, 9), **params) -> Model:
    """Return the model ``name`` of :data:`MODELS` with parameters ``params``.

    ``lambda`` is a Python keyword: pass it as ``lambda_=1.0`` or ``**{"lambda": 1.0}``.

    Raises
    ------
    InputError
        Unknown model name (the valid ones are listed) or parameter, or bad values.
    """
    if isinstance(name, Model):
        if params:
            raise InputError("make_model: parameters given together with a model instance")
        return name
    check_choice(name, MODELS, name="model")
    params = {("lambda" if k == "lambda_" else k): v for k, v in params.items()}
    check_unknown_keys(params, MODELS[name].params, where_=f"model {name!r}")
    return MODELS[name](classes=classes, **params)
