"""Commit markers: '<output>.commit.json', written last beside each output (and each window
part), say what made it: the input's identity (each file's name, size and ETag or mtime), the
settings that change outputs, the backend, the weights' SHA-256 and the package version. A
rerun skips an output only when its marker matches what this run would make, and says why not
otherwise."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from orstereo_ros import __version__
from orstereo_ros.apps.process import ProcessOptions
from orstereo_ros.apps.store import (
    Location,
    StoreError,
    info,
    listing,
    read_bytes,
    write_bytes,
)
from orstereo_ros.errors import BagError

__all__ = ['MARKER_SUFFIX', 'CommitMarker', 'Recipe', 'differences', 'files_of',
           'marker_location', 'output_settings', 'read_marker', 'recipe_for', 'verdict',
           'weights_digest', 'write_marker']

MARKER_SUFFIX = '.commit.json'
FORMAT = 1
# Parameters that name a file rather than change a value: the weights enter by their hash.
_NOT_SETTINGS = frozenset({'weights'})


def output_settings(options: ProcessOptions) -> dict[str, Any]:
    """The settings an output depends on: every node parameter (but the weights' path) and
    the offline options (topics copied, outputs left out, compression)."""
    settings = {k: v for k, v in sorted(options.params.items()) if k not in _NOT_SETTINGS}
    settings['inputs_copied'] = options.inputs
    settings['left_out'] = sorted(options.left_out)
    settings['compression'] = getattr(options.compression, 'value', str(options.compression))
    return json.loads(json.dumps(settings, default=str))


def weights_digest(options: ProcessOptions, data: bytes | None = None) -> str | None:
    """SHA-256 of the learned backend's weights (`data`, else the file the options name or
    the shipped one); None for sgbm.

    Raises:
        BagError: the weights cannot be read.
    """
    if not options.backend.startswith('orstereo'):
        return None
    if data is None:
        path = options.params.get('weights')
        if not path:
            from orstereo_ros.engine.engine import default_weights_path

            path = default_weights_path()
        try:
            data = Path(path).read_bytes()
        except OSError as err:
            raise BagError(f'cannot read the weights {path}: {err}') from err
    return hashlib.sha256(data).hexdigest()


@dataclass(frozen=True)
class Recipe:
    """What an output is made from and how: equal recipes give equal outputs."""

    input: list[list[Any]]          # [[file name, size, ETag or mtime], ...]
    settings: dict[str, Any]
    backend: str
    weights_sha256: str | None
    version: str = __version__
    window: list[int] | None = None  # a part: [index, start ns, stop ns]; None: whole bag
    windows: int = 1                 # parts of the bag (its layout)

    def part(self, index: int, window: tuple[int, int], count: int) -> Recipe:
        """The recipe of window part `index` of `count`."""
        return Recipe(self.input, self.settings, self.backend, self.weights_sha256,
                      self.version, [index, int(window[0]), int(window[1])], count)


def recipe_for(identity: list[list[Any]], options: ProcessOptions, weights: str | None,
               windows: int = 1) -> Recipe:
    """The recipe of an output of the bag with `identity` under `options`."""
    return Recipe(identity, output_settings(options), options.backend, weights, __version__,
                  None, windows)


@dataclass
class CommitMarker:
    """A committed output: its recipe, the files it wrote (name, size), its counts and, for a
    window part, the metadata of its file (so that the bag's metadata.yaml is written from the
    markers, without reading the parts)."""

    recipe: Recipe
    outputs: list[list[Any]]
    frames: int = 0
    failures: int = 0
    part_metadata: dict[str, Any] | None = None
    format: int = FORMAT
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> str:
        """The marker's text."""
        return json.dumps(asdict(self), indent=1, sort_keys=True) + '\n'

    @classmethod
    def from_json(cls, text: str | bytes) -> CommitMarker:
        """Parse a marker.

        Raises:
            ValueError: not a marker of this format.
        """
        doc = json.loads(text)
        if not isinstance(doc, dict) or doc.get('format') != FORMAT:
            raise ValueError('not a commit marker of format 1')
        return cls(Recipe(**doc['recipe']), doc['outputs'], int(doc['frames']),
                   int(doc['failures']), doc.get('part_metadata'), FORMAT,
                   doc.get('extra') or {})


def marker_location(output: Location) -> Location:
    """'<output>.commit.json', beside the output."""
    return output.with_suffix_added(MARKER_SUFFIX)


def read_marker(output: Location) -> CommitMarker | None:
    """The marker of `output`; None when there is none or it is not one (a torn or foreign
    file: the output is redone).

    Raises:
        StoreError: the store fails.
    """
    try:
        return CommitMarker.from_json(read_bytes(marker_location(output)))
    except FileNotFoundError:
        return None
    except (ValueError, KeyError, TypeError):
        return None
    except StoreError:
        raise


def write_marker(output: Location, marker: CommitMarker) -> None:
    """Write the marker of `output` (after everything it names is in place)."""
    write_bytes(marker_location(output), marker.to_json().encode())


def _changed(name: str, old: Any, new: Any) -> str:
    return f'{name} {old!r} -> {new!r}'


def differences(old: Recipe | None, new: Recipe) -> list[str]:
    """Why an output made by `old` is not what `new` makes ([] when it is)."""
    if old is None:
        return ['no commit marker']
    why = []
    if old.input != new.input:
        before = {f[0]: f[1:] for f in old.input}
        after = {f[0]: f[1:] for f in new.input}
        names = sorted(set(before) | set(after))
        changed = [n for n in names if before.get(n) != after.get(n)]
        why.append(f'input changed ({", ".join(changed[:3])}: size/ETag)')
    if old.backend != new.backend:
        why.append(_changed('backend', old.backend, new.backend))
    keys = sorted(set(old.settings) | set(new.settings))
    settings = [_changed(k, old.settings.get(k), new.settings.get(k)) for k in keys
                if old.settings.get(k) != new.settings.get(k)]
    if settings:
        why.append('settings changed: ' + ', '.join(settings[:4]) +
                   (f' (+{len(settings) - 4} more)' if len(settings) > 4 else ''))
    if old.weights_sha256 != new.weights_sha256:
        before, after = (old.weights_sha256 or 'none')[:12], (new.weights_sha256 or 'none')[:12]
        why.append(f'weights changed (SHA-256 {before} -> {after})')
    if old.version != new.version:
        why.append(_changed('package version', old.version, new.version))
    if (old.window, old.windows) != (new.window, new.windows):
        why.append(f'windows changed ({old.windows} -> {new.windows})')
    return why


def files_of(output: Location) -> list[list[Any]]:
    """[[name, size], ...] of what is at `output`: the file, or the files inside the folder."""
    found = info(output)
    if found is None:
        return []
    if found.get('type') != 'directory':
        return [[output.name, int(found['size'])]]
    return [[str(e['name']).rstrip('/').rsplit('/', 1)[-1], int(e.get('size') or 0)]
            for e in listing(output) if e.get('type') != 'directory']


def verdict(output: Location, recipe: Recipe) -> tuple[CommitMarker | None, list[str]]:
    """The marker of `output` and why it does not match `recipe` ([]: it matches, and every
    file it names is there with its size).

    Raises:
        StoreError: the store fails.
    """
    marker = read_marker(output)
    why = differences(marker.recipe if marker else None, recipe)
    if not why:
        sizes = {name: size for name, size in files_of(output)}
        if any(sizes.get(name) != size for name, size in marker.outputs):
            why = ['output changed since its commit']
    return marker, why
