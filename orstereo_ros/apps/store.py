"""Where bags live: local paths or object-store URIs (s3://bucket/key), through fsspec.

fsspec (with s3fs for s3://) is the one filesystem interface that Ray, pandas, Dask and
PyTorch's own tools already speak: the same calls (ls, info, get, put, pipe, rm) for a local
disk, S3, MinIO and Ceph (any S3 endpoint), and, with its other back ends, GCS or Azure. s3fs
takes credentials and endpoint the standard botocore way (AWS_ACCESS_KEY_ID /
AWS_SECRET_ACCESS_KEY, AWS_PROFILE and ~/.aws, instance roles, AWS_ENDPOINT_URL), and writes
an object in one PUT (atomic: a reader sees all of it or nothing) and, with If-None-Match,
creates one only where none is (claims.py). pyarrow's filesystems would pull in all of
pyarrow (150 MB) for no more than this.

A local path is a Location too (protocol 'file'), so the fleet's code has one path for both;
the in-process path keeps reading and writing local bags in place.
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from orstereo_ros.bag.metadata import METADATA_FILE
from orstereo_ros.errors import OrstereoError

__all__ = ['REMOTE_PROTOCOLS', 'Location', 'StoreError', 'StoredBag', 'StoredFile',
           'find_bags', 'is_uri', 'parse', 'stored_bag']

REMOTE_PROTOCOLS = ('s3',)  # what fsspec is asked for; others are refused by name
_SCHEME = re.compile(r'^([A-Za-z][A-Za-z0-9+.-]*)://(.*)$')
_FILESYSTEMS: dict[str, Any] = {}  # per protocol and settings, per process (kept connections)
# The environment a store's filesystem is made from (a change makes another one).
_ENV = ('AWS_ENDPOINT_URL', 'AWS_ENDPOINT_URL_S3', 'AWS_PROFILE', 'AWS_ACCESS_KEY_ID',
        'AWS_SECRET_ACCESS_KEY', 'AWS_SESSION_TOKEN', 'AWS_SHARED_CREDENTIALS_FILE',
        'AWS_CONFIG_FILE')


class StoreError(OrstereoError):
    """A bad URI, missing credentials, an unreachable or refusing store."""


def is_uri(text: str | os.PathLike[str]) -> bool:
    """True for 'scheme://...' (anything but a plain local path)."""
    return isinstance(text, str) and _SCHEME.match(text) is not None \
        and not text.startswith('file://')


@dataclass(frozen=True)
class Location:
    """A file or folder: protocol 'file' (a local path) or 's3' ('bucket/key', no slash at
    either end)."""

    protocol: str
    path: str

    def __str__(self) -> str:
        return self.path if self.is_local else f'{self.protocol}://{self.path}'

    @property
    def is_local(self) -> bool:
        """True for a local path."""
        return self.protocol == 'file'

    @property
    def name(self) -> str:
        """The last component ('a_depth', 'b.mcap')."""
        return self.path.rstrip('/').rsplit('/', 1)[-1]

    @property
    def local_path(self) -> Path:
        """The path of a local Location."""
        if not self.is_local:
            raise StoreError(f'{self} is not a local path')
        return Path(self.path)

    def child(self, name: str) -> Location:
        """`name` inside this folder."""
        return Location(self.protocol, f'{self.path.rstrip("/")}/{name}')

    def sibling(self, name: str) -> Location:
        """`name` beside this one."""
        head = self.path.rstrip('/').rpartition('/')[0]
        return Location(self.protocol, f'{head}/{name}' if head or self.is_local else name)

    def with_suffix_added(self, suffix: str) -> Location:
        """'<this><suffix>' beside it (a marker or a lock)."""
        return Location(self.protocol, self.path.rstrip('/') + suffix)


def parse(uri: str | os.PathLike[str]) -> Location:
    """A Location of a local path or an 's3://bucket/key' URI.

    Raises:
        StoreError: a scheme other than s3 (and file), or an s3 URI without a bucket.
    """
    text = os.fspath(uri)
    match = _SCHEME.match(text)
    if match is None:
        return Location('file', str(Path(text)))
    scheme, rest = match.group(1).lower(), match.group(2)
    if scheme == 'file':
        return Location('file', str(Path(rest)))
    if scheme in ('s3a', 's3n'):
        scheme = 's3'
    if scheme not in REMOTE_PROTOCOLS:
        raise StoreError(f'unsupported URI {text!r}: expected a local path or '
                         f's3://BUCKET/PREFIX (S3, MinIO, Ceph: set AWS_ENDPOINT_URL)')
    bucket = rest.split('/', 1)[0]
    if not re.fullmatch(r'[a-z0-9][a-z0-9.\-]{1,61}[a-z0-9]', bucket):
        raise StoreError(f'bad URI {text!r}: expected s3://BUCKET/PREFIX with a bucket name '
                         f'of 3-63 lower-case letters, digits, dots and hyphens')
    return Location(scheme, rest.strip('/'))


def filesystem(loc: Location) -> Any:
    """The fsspec filesystem of `loc` (one per protocol and AWS environment, per process). s3:
    s3fs with botocore's own credential chain (keys, AWS_PROFILE and ~/.aws, instance roles);
    AWS_ENDPOINT_URL_S3 or AWS_ENDPOINT_URL names a non-AWS endpoint (MinIO, Ceph)."""
    env = tuple(os.environ.get(name, '') for name in _ENV)
    key = f'{loc.protocol} {env}'
    if key not in _FILESYSTEMS:
        import fsspec

        kwargs: dict[str, Any] = {}
        if loc.protocol == 's3':
            try:
                import s3fs  # noqa: F401  (fsspec's s3:// back end)
            except ImportError as err:
                raise StoreError(f'{loc}: s3:// needs s3fs (pip install s3fs)') from err
            endpoint = os.environ.get('AWS_ENDPOINT_URL_S3') or os.environ.get(
                'AWS_ENDPOINT_URL')
            kwargs = {'config_kwargs': {'connect_timeout': 10, 'read_timeout': 120,
                                        'retries': {'max_attempts': 3}},
                      'skip_instance_cache': True}
            if endpoint:
                kwargs['endpoint_url'] = endpoint
            if os.environ.get('AWS_PROFILE'):
                kwargs['profile'] = os.environ['AWS_PROFILE']
        _FILESYSTEMS[key] = fsspec.filesystem(loc.protocol, **kwargs)
    return _FILESYSTEMS[key]


def _endpoint() -> str:
    return os.environ.get('AWS_ENDPOINT_URL_S3') or os.environ.get('AWS_ENDPOINT_URL') or \
        'the AWS default endpoint'


@contextlib.contextmanager
def translated(loc: Location, doing: str) -> Iterator[None]:
    """Store failures as StoreError naming `loc` and what was being done; a missing object is
    FileNotFoundError (callers decide)."""
    try:
        yield
    except FileNotFoundError:
        raise
    except StoreError:
        raise
    except PermissionError as err:
        raise StoreError(f'{doing} {loc}: access denied ({err}); check the credentials '
                         f'(AWS_ACCESS_KEY_ID/AWS_SECRET_ACCESS_KEY or AWS_PROFILE) and the '
                         f'bucket policy') from err
    except Exception as err:  # noqa: BLE001  (botocore, aiohttp and OS errors, by name below)
        name = type(err).__name__
        text = f'{name}: {err}'
        if 'NoCredentials' in name or 'Unable to locate credentials' in text:
            msg = (f'{doing} {loc}: no credentials found: set AWS_ACCESS_KEY_ID and '
                   f'AWS_SECRET_ACCESS_KEY, or AWS_PROFILE (~/.aws/credentials)')
        elif 'EndpointConnection' in name or 'ConnectTimeout' in name or \
                'ClientConnector' in name or 'Could not connect' in text or \
                isinstance(err, ConnectionError):
            msg = f'{doing} {loc}: cannot reach the object store at {_endpoint()} ({text})'
        elif 'NoSuchBucket' in text:
            msg = f'{doing} {loc}: no such bucket'
        else:
            msg = f'{doing} {loc}: {text}'
        raise StoreError(msg) from err


def info(loc: Location) -> dict[str, Any] | None:
    """fsspec info of `loc` (size, type, ETag or mtime), None when nothing is there."""
    if loc.is_local:
        path = loc.local_path
        if not (path.exists() or path.is_symlink()):
            return None
        stat = path.stat()
        return {'name': str(path), 'size': stat.st_size,
                'type': 'directory' if path.is_dir() else 'file', 'mtime_ns': stat.st_mtime_ns}
    fs = filesystem(loc)
    with translated(loc, 'cannot look up'):
        try:
            fs.invalidate_cache(loc.path)  # other processes write here: never a cached answer
            return fs.info(loc.path)
        except FileNotFoundError:
            return None


def listing(loc: Location) -> list[dict[str, Any]]:
    """The entries directly inside folder `loc` (fsspec ls, with details); [] for none."""
    if loc.is_local:
        path = loc.local_path
        if not path.is_dir():
            return []
        return [info(Location('file', str(p))) for p in sorted(path.iterdir())]
    fs = filesystem(loc)
    with translated(loc, 'cannot list'):
        try:
            fs.invalidate_cache(loc.path)
            return sorted(fs.ls(loc.path, detail=True, refresh=True), key=lambda e: e['name'])
        except FileNotFoundError:
            return []


def read_bytes(loc: Location) -> bytes:
    """The whole object (small ones: metadata, markers).

    Raises:
        FileNotFoundError: nothing there. StoreError: the store fails.
    """
    if loc.is_local:
        return loc.local_path.read_bytes()
    with translated(loc, 'cannot read'):
        return filesystem(loc).cat_file(loc.path)


def write_bytes(loc: Location, data: bytes) -> None:
    """Write an object whole: one PUT, or a local temporary renamed into place."""
    if loc.is_local:
        path = loc.local_path
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f'{path.name}.{os.getpid()}-{secrets.token_hex(3)}.tmp')
        try:
            with open(tmp, 'wb') as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        return
    with translated(loc, 'cannot write'):
        filesystem(loc).pipe_file(loc.path, data)


def create_exclusive(loc: Location, data: bytes) -> bool:
    """Create `loc` holding `data` only where nothing is (O_EXCL; S3 If-None-Match: *); False
    when something already was."""
    if loc.is_local:
        path = loc.local_path
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            return False
        with os.fdopen(fd, 'wb') as f:
            f.write(data)
        return True
    with translated(loc, 'cannot create'):
        try:
            filesystem(loc).pipe_file(loc.path, data, mode='create')
        except FileExistsError:
            return False
        except Exception as err:  # s3fs passes PreconditionFailed through on some versions
            if 'PreconditionFailed' in f'{type(err).__name__} {err}' or '412' in str(err):
                return False
            raise
    return True


def remove(loc: Location) -> None:
    """Remove a file or a folder (recursively); nothing there is no error."""
    if loc.is_local:
        path = loc.local_path
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
        return
    fs = filesystem(loc)
    with translated(loc, 'cannot remove'):
        with contextlib.suppress(FileNotFoundError):
            fs.rm(loc.path, recursive=True)
        fs.invalidate_cache(loc.path)


def download(loc: Location, target: Path) -> None:
    """Copy object `loc` to the local file `target`."""
    target.parent.mkdir(parents=True, exist_ok=True)
    with translated(loc, 'cannot download'):
        filesystem(loc).get_file(loc.path, str(target))


def upload(source: Path, loc: Location) -> None:
    """Copy the local file `source` to `loc`: one object (a multipart upload is made visible
    whole), or locally a temporary renamed into place."""
    if loc.is_local:
        path = loc.local_path
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f'{path.name}.{os.getpid()}-{secrets.token_hex(3)}.tmp')
        try:
            shutil.copyfile(source, tmp)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        return
    with translated(loc, 'cannot upload to'):
        filesystem(loc).put_file(str(source), loc.path)


# -- bags in a store -----------------------------------------------------------------------------
@dataclass(frozen=True)
class StoredFile:
    """One object of a bag: its name inside the bag, size and tag (ETag, or local mtime ns)."""

    name: str
    size: int
    tag: str


@dataclass(frozen=True)
class StoredBag:
    """A bag in a store: a bare .mcap object, or a folder of objects (metadata.yaml and its
    .mcap files); `files` is its identity (names, sizes, tags) as the listing gave it."""

    location: Location
    files: tuple[StoredFile, ...]
    is_folder: bool

    @property
    def name(self) -> str:
        """The bag's name without '.mcap'."""
        name = self.location.name
        return name[:-5] if name.endswith('.mcap') and not self.is_folder else name

    @property
    def size(self) -> int:
        """Bytes of all its files."""
        return sum(f.size for f in self.files)

    def identity(self) -> list[list[Any]]:
        """[[name, size, tag], ...] in name order: what a commit marker records."""
        return [[f.name, f.size, f.tag] for f in sorted(self.files, key=lambda f: f.name)]


def _tag(entry: dict[str, Any]) -> str:
    for key in ('ETag', 'etag', 'ETAG'):
        if entry.get(key):
            return str(entry[key]).strip('"')
    if 'mtime_ns' in entry:
        return f'mtime:{entry["mtime_ns"]}'
    return f'mtime:{entry.get("LastModified", entry.get("mtime", ""))}'


def _entry_name(entry: dict[str, Any]) -> str:
    return str(entry['name']).rstrip('/').rsplit('/', 1)[-1]


def _is_bag_folder(name: str, entries: list[dict[str, Any]]) -> bool:
    names = [_entry_name(e) for e in entries if e.get('type') != 'directory']
    if METADATA_FILE in names:
        return True
    mcaps = [n for n in names if n.endswith('.mcap')]
    pattern = re.compile(rf'^{re.escape(name)}_(\d+)\.mcap$')
    indexes = sorted(int(m.group(1)) for n in mcaps if (m := pattern.match(n)))
    return bool(mcaps) and len(indexes) == len(mcaps) and indexes == list(range(len(mcaps)))


def stored_bag(loc: Location) -> StoredBag | None:
    """The bag at `loc` (a .mcap object or a bag folder), None when `loc` is no bag."""
    found = info(loc)
    if found is None:
        return None
    if found.get('type') != 'directory':
        if not loc.name.endswith('.mcap'):
            return None
        return StoredBag(loc, (StoredFile(loc.name, int(found['size']), _tag(found)),), False)
    entries = listing(loc)
    if not _is_bag_folder(loc.name, entries):
        return None
    files = tuple(StoredFile(_entry_name(e), int(e.get('size') or 0), _tag(e))
                  for e in entries if e.get('type') != 'directory'
                  and (_entry_name(e).endswith('.mcap') or _entry_name(e) == METADATA_FILE))
    return StoredBag(loc, files, True)


def _skipped_name(name: str) -> bool:
    """Markers, locks and temporaries are not bags."""
    from orstereo_ros.bag.writer import TEMPORARY_MARK

    return TEMPORARY_MARK in name or name.endswith(('.json', '.lock', '.tmp'))


def find_bags(loc: Location) -> list[StoredBag]:
    """The bags at `loc`: `loc` itself when it is a bag, else the bags one level inside it
    (bare .mcap objects and bag folders), by name. Outputs of process_bag inside (with a commit
    marker beside them) are left out.

    Raises:
        StoreError: nothing at `loc`, no bag there, or the store fails.
    """
    bag = stored_bag(loc)
    if bag is not None:
        return [bag]
    entries = listing(loc)
    if not entries:
        raise StoreError(f'no such bag or folder: {loc}')
    names = {_entry_name(e) for e in entries}
    bags = []
    for entry in entries:
        name = _entry_name(entry)
        if _skipped_name(name) or f'{name}.commit.json' in names:
            continue
        if entry.get('type') == 'directory' or name.endswith('.mcap'):
            found = stored_bag(loc.child(name))
            if found is not None:
                bags.append(found)
    if not bags:
        raise StoreError(f'{loc} is neither a bag nor a folder of bags')
    return bags
