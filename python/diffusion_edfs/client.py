"""A client of ``edf serve`` (docs/SERVE.md), with the standard library alone: numpy clouds
in, the :class:`~diffusion_edfs.Sample` of :meth:`Policy.sample` out.

>>> from diffusion_edfs.client import Client                            # doctest: +SKIP
>>> c = Client("http://127.0.0.1:8080")                                 # doctest: +SKIP
>>> c.health()["task"]                                                  # doctest: +SKIP
>>> pick = c.pick(scene, colors, seed=0)                                # doctest: +SKIP
>>> place = c.place(scene_id=pick.scene_id, grasp=held, seed=0)         # doctest: +SKIP
"""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from dataclasses import dataclass
from typing import Any, Dict, Optional

import numpy as np
import numpy.typing as npt

from .errors import EdfError, InputError
from .policy import Sample

__all__ = [
    "Client",
    "QueueFullError",
    "ServedSample",
    "ServerConnectionError",
    "ServerError",
    "ServerInputError",
    "UnknownSceneError",
]


class ServerError(EdfError):
    """An error answer of ``edf serve`` (a 500 ``failed``: the models or the sampler failed),
    and the base of the client's other errors.

    Attributes:
        status: the HTTP status (``None`` when no answer came).
        code: the answer's ``code`` (``failed``, ``queue_full``, ``units``, ...), or ``None``.
    """

    def __init__(self, message: str, status: Optional[int] = None, code: Optional[str] = None):
        super().__init__(message)
        self.status = status
        self.code = code


class ServerInputError(ServerError, InputError):
    """The server refused the request (400 ``bad_json``; 422 ``empty``, ``non_finite``,
    ``colors``, ``units``, ``nothing_in_crop``, ``missing_field``, ``bad_field``): the message
    names the field and what was expected. Also an :class:`~diffusion_edfs.InputError`."""


class UnknownSceneError(ServerInputError):
    """404 ``unknown_scene``: the ``scene_id`` is not in the server's cache (never sent, or
    evicted); send the scene cloud instead."""


class QueueFullError(ServerError):
    """503 ``queue_full``: ``--queue`` requests are already waiting; retry later."""


class ServerConnectionError(ServerError, ConnectionError):
    """No answer: the server cannot be reached, or it closed the connection or did not answer
    within the timeout. Also a :class:`ConnectionError`."""


@dataclass(frozen=True)
class ServedSample(Sample):
    """A :class:`~diffusion_edfs.Sample` answered by the server, with what the server adds.

    ``collisions`` (place with the check on) holds, per sample, the grasp points within the
    collision radius for the kept samples and ``-1`` for those the ranking dropped (the server
    reports the kept ones only); ``timings`` has ``queue_s`` too.

    Attributes:
        scene_id: the digest of the (cropped) scene cloud, to pass as ``scene_id`` to a later
            request on the same scene.
        cached_encodings: scene encodings the server reused from its cache (0 to 3).
        answer: the whole JSON answer (``infer.json`` of ``edf infer``).
    """

    scene_id: str = ""
    cached_encodings: int = 0
    answer: Optional[Dict[str, Any]] = None


def _rows(name: str, a: Optional[npt.ArrayLike]) -> Optional[list]:
    if a is None:
        return None
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise InputError(f"{name}: expected an array of shape (N, 3) of numbers ({e})") from e
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{name}: expected an array of shape (N, 3), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        row = int(np.argwhere(~np.isfinite(arr))[0][0])
        raise InputError(f"{name}: row {row} is {arr[row].tolist()}: every entry must be finite")
    return arr.tolist()


def _sample(answer: Dict[str, Any]) -> ServedSample:
    poses = np.array(answer["samples_all"], dtype=np.float64).reshape(-1, 7)
    ranked = answer["ranked"]
    kept = np.array([r["sample"] for r in ranked], dtype=np.int64)
    energies = np.array([r["energy"] for r in ranked], dtype=np.float64)
    collisions = None
    if any(r.get("collisions") is not None for r in ranked):
        collisions = np.full(len(poses), -1, dtype=np.int64)
        for r in ranked:
            if r.get("collisions") is not None:
                collisions[r["sample"]] = r["collisions"]
    chosen = answer["chosen"]
    return ServedSample(
        poses=poses,
        kept=kept,
        energies=energies,
        chosen=int(chosen["sample"]),
        pose=np.array(chosen["pose"], dtype=np.float64),
        pushed_m=chosen.get("pushed_m"),
        collisions=collisions,
        timings={k: float(v) for k, v in answer["timings"].items() if v is not None},
        scene_id=answer["scene_id"],
        cached_encodings=int(answer["cached_encodings"]),
        answer=answer,
    )


class Client:
    """A client of the ``edf serve`` at ``url`` (``http://HOST:PORT``).

    Each call is one HTTP request (a new connection), so one client may be used from several
    threads. ``timeout`` is the seconds to wait for an answer (a request waits for the ones
    queued before it).
    """

    def __init__(self, url: str = "http://127.0.0.1:8080", *, timeout: float = 600.0) -> None:
        if not url.startswith(("http://", "https://")):
            raise InputError(f"url: expected http://HOST:PORT, got {url!r}")
        if not timeout > 0:
            raise InputError(f"timeout: expected seconds above 0, got {timeout!r}")
        self.url = url.rstrip("/")
        self.timeout = float(timeout)

    def __repr__(self) -> str:
        return f"Client({self.url!r})"

    def _request(self, method: str, path: str, body: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
        data = None if body is None else json.dumps(body, allow_nan=False).encode()
        req = urllib.request.Request(
            self.url + path,
            data=data,
            method=method,
            headers={"Content-Type": "application/json"} if data is not None else {},
        )
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as r:
                return json.loads(r.read())
        except urllib.error.HTTPError as e:
            raise _error(method, path, e.code, e.read()) from None
        except (urllib.error.URLError, OSError) as e:
            reason = getattr(e, "reason", e)
            raise ServerConnectionError(f"{method} {self.url}{path}: no answer ({reason})") from e
        except ValueError as e:
            raise ServerError(f"{method} {self.url}{path}: the answer is not JSON ({e})") from e

    def health(self) -> Dict[str, Any]:
        """``GET /health``: ``status``, ``run``, ``task``, ``queue_capacity``, ``queued``
        (requests waiting now), ``cache_capacity``.

        Raises:
            ServerConnectionError: no answer.
        """
        return self._request("GET", "/health")

    def sample(
        self,
        stage: str,
        scene: Optional[npt.ArrayLike] = None,
        scene_colors: Optional[npt.ArrayLike] = None,
        *,
        scene_id: Optional[str] = None,
        grasp: Optional[npt.ArrayLike] = None,
        grasp_colors: Optional[npt.ArrayLike] = None,
        seed: int = 0,
        samples: Optional[int] = None,
    ) -> ServedSample:
        """``POST /v1/pick`` or ``/v1/place``: samples ``stage`` on the server.

        Args:
            stage: ``"pick"`` or ``"place"``.
            scene: ``(N, 3)`` scene cloud, world frame, metres (or give ``scene_id``).
            scene_colors: ``(N, 3)`` RGB in ``[0, 1]`` (default grey).
            scene_id: the ``scene_id`` of an earlier answer instead of ``scene``: the server
                reuses that scene's encodings.
            grasp: ``(M, 3)`` grasp cloud, TCP frame, metres; optional for the pick (the open
                gripper), required for the place.
            grasp_colors: ``(M, 3)`` RGB in ``[0, 1]``.
            seed: seed of the Langevin cascade.
            samples: poses to sample (server default: 20 for the pick, 10 for the place).

        Raises:
            InputError: a cloud that is not ``(N, 3)`` or not finite, an unknown stage
                (checked here, before sending).
            ServerInputError: the server refused the request (400, 422), naming the field.
            UnknownSceneError: ``scene_id`` is not in the server's cache (404).
            QueueFullError: the server's queue is full (503).
            ServerError: the sampling failed on the server (500).
            ServerConnectionError: no answer.
        """
        if stage not in ("pick", "place"):
            raise InputError(f'stage: expected "pick" or "place", got {stage!r}')
        body: Dict[str, Any] = {"seed": int(seed)}
        for key, value in (
            ("scene", _rows("scene", scene)),
            ("scene_colors", _rows("scene_colors", scene_colors)),
            ("grasp", _rows("grasp", grasp)),
            ("grasp_colors", _rows("grasp_colors", grasp_colors)),
        ):
            if value is not None:
                body[key] = value
        if scene_id is not None:
            body["scene_id"] = scene_id
        if samples is not None:
            body["samples"] = int(samples)
        return _sample(self._request("POST", f"/v1/{stage}", body))

    def pick(
        self,
        scene: Optional[npt.ArrayLike] = None,
        scene_colors: Optional[npt.ArrayLike] = None,
        **kwargs: Any,
    ) -> ServedSample:
        """``sample("pick", ...)``."""
        return self.sample("pick", scene, scene_colors, **kwargs)

    def place(
        self,
        scene: Optional[npt.ArrayLike] = None,
        scene_colors: Optional[npt.ArrayLike] = None,
        **kwargs: Any,
    ) -> ServedSample:
        """``sample("place", ...)``: pass ``grasp`` (the gripper holding the object)."""
        return self.sample("place", scene, scene_colors, **kwargs)


def _error(method: str, path: str, status: int, body: bytes) -> ServerError:
    try:
        d = json.loads(body)
        message, code = str(d["error"]), str(d["code"])
    except (ValueError, KeyError, TypeError):
        message, code = body.decode("utf-8", "replace").strip() or f"HTTP {status}", None
    text = f"{method} {path}: {status} {code or ''}: {message}".replace(":  :", ":")
    if status == 503 and code == "queue_full":
        return QueueFullError(text, status, code)
    if status == 404 and code == "unknown_scene":
        return UnknownSceneError(text, status, code)
    if 400 <= status < 500:
        return ServerInputError(text, status, code)
    return ServerError(text, status, code)
