"""The vehicle's mission, fence and rally lists on disk, so a restarted vehicle holds what it last
acknowledged (PX4 keeps them in its dataman across reboots).

Written whole and atomically (a temporary file, fsync, rename) after every change the vehicle
acknowledges, beside the parameter file: `<param file>.missions.json`. A file that cannot be read
or holds items the vehicle would refuse is set aside as `.bad` and the vehicle starts empty; an
upload is never half stored.
"""
import dataclasses
import json
import os

from .mission import MAX_ITEMS, TYPE_NAMES, MissionItem

_FIELDS = [f.name for f in dataclasses.fields(MissionItem)]


class MissionStore:
    def __init__(self, path, log=print):
        self.path = path
        self.log = log

    def save(self, lists: dict):
        if not self.path:
            return
        doc = {TYPE_NAMES[t]: [[getattr(it, f) for f in _FIELDS] for it in items] for t, items in lists.items()}
        os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
        tmp = f"{self.path}.tmp"
        with open(tmp, "w") as f:
            json.dump({"fields": _FIELDS, "lists": doc}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)

    def load(self, validate_item) -> dict:
        """{mission type: [MissionItem]} as stored, or {} when there is nothing (usable) on disk."""
        if not self.path or not os.path.exists(self.path):
            return {}
        try:
            with open(self.path) as f:
                doc = json.load(f)
            lists = {t: self._items(doc, name, validate_item) for t, name in TYPE_NAMES.items()}
        except (OSError, ValueError, TypeError, KeyError) as exc:
            self.log(f"[missions] cannot use {self.path} ({exc}); kept as {self.path}.bad, starting empty")
            try:
                os.replace(self.path, f"{self.path}.bad")
            except OSError:
                pass
            return {}
        return lists

    @staticmethod
    def _items(doc, name, validate_item):
        if doc["fields"] != _FIELDS:
            raise ValueError("written by another version")
        rows = doc["lists"].get(name, [])
        if len(rows) > MAX_ITEMS:
            raise ValueError(f"{len(rows)} {name} items")
        items = []
        for seq, row in enumerate(rows):
            item = MissionItem(**dict(zip(_FIELDS, row)))
            if item.seq != seq:
                raise ValueError(f"{name} item {seq} out of sequence")
            if validate_item(item) is not None:
                raise ValueError(f"{name} item {seq} (command {item.command}) is not one this vehicle flies")
            items.append(item)
        return items
