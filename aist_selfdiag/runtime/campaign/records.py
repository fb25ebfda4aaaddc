"""The campaign folder: campaign.json with the definition and one record per finished run,
written as runs finish; run folders and bag digests.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
from pathlib import Path
from typing import Any

from aist_selfdiag.runtime.campaign.spec import FORMAT, VERSION
from aist_selfdiag.runtime.config import (
    ConfigError,
)

# --- the campaign folder -----------------------------------------------------------------

class CampaignFolder:
    """DIR/campaign.json, rewritten (atomically) whenever a run's record is added."""

    def __init__(self, path: Path, doc: dict[str, Any]):
        self.path = Path(path)
        self.file = self.path / 'campaign.json'
        self.doc = doc

    @classmethod
    def create(cls, path: Path, doc: dict[str, Any]) -> CampaignFolder:
        if (Path(path) / 'campaign.json').exists():
            raise ConfigError(f'{path} holds a campaign already; continue it with '
                              f'--resume {path}')
        Path(path).mkdir(parents=True, exist_ok=True)
        folder = cls(path, doc)
        folder.save()
        return folder

    @classmethod
    def open(cls, path: Path) -> CampaignFolder:
        file = Path(path) / 'campaign.json'
        if not file.is_file():
            raise ConfigError(f'{path} is no campaign (no campaign.json)')
        try:
            doc = json.loads(file.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            raise ConfigError(f'{file} is not a campaign file (not JSON)') from None
        if not isinstance(doc, dict) or doc.get('format') != FORMAT \
                or not isinstance(doc.get('plan'), list) \
                or not isinstance(doc.get('runs'), list):
            raise ConfigError(f'{file} is not a campaign file')
        if doc.get('version') != VERSION:
            raise ConfigError(f'{file}: campaign format version {doc.get("version")}, '
                              f'this code reads {VERSION}')
        return cls(path, doc)

    def save(self) -> None:
        tmp = self.file.with_name(f'.campaign.json.{os.getpid()}.tmp')
        tmp.write_text(json.dumps(self.doc, indent=1))
        os.replace(tmp, self.file)

    def recorded(self) -> set[int]:
        return {r['index'] for r in self.doc['runs']}

    def missing(self) -> list[dict[str, Any]]:
        done = self.recorded()
        return [p for p in self.doc['plan'] if p['index'] not in done]

    def add(self, record: dict[str, Any]) -> bool:
        """Keep a run's record; False (and nothing kept) if that run has one already."""
        if record['index'] in self.recorded():
            return False
        self.doc['runs'].append(record)
        self.doc['runs'].sort(key=lambda r: r['index'])
        self.save()
        return True

    def spec(self, index: int, out_root: Path, session: int, no_bags: bool = False
             ) -> dict[str, Any]:
        """What a worker needs to do run ``index``: texts, seed, folder (no local paths)."""
        plan = self.doc['plan'][index]
        var = self.doc['variants'][plan['value_index']]
        return {'campaign': self.doc['id'], 'session': session, 'index': index,
                'seed': plan['seed'], 'value_index': plan['value_index'],
                'value': plan['value'], 'scenario_name': self.doc['scenario']['name'],
                'scenario_text': var['scenario'], 'params_text': var['params'],
                'knowledge': self.doc['knowledge'], 'out_root': str(out_root),
                'no_bags': no_bags,
                'stop_event': f"aist-campaign-{self.doc['id']}-s{session}-stop"}


# --- one run, on a worker ----------------------------------------------------------------

def claim_dir(root: Path, name: str) -> Path:
    """A new folder root/name, or name.2, name.3, ... if an earlier attempt left one."""
    root.mkdir(parents=True, exist_ok=True)
    for n in range(1, 10000):
        d = root / (name if n == 1 else f'{name}.{n}')
        try:
            d.mkdir()
            return d
        except FileExistsError:
            continue
    raise RuntimeError(f'no free folder for {name} in {root}')


def bag_digest(bag: Path) -> dict[str, str]:
    """Per topic: sha256 over (log time, length, payload) of each message in recorded order
    (u64 little-endian, u64 little-endian, the CDR bytes).

    Equal digests mean the same messages with the same stamps, byte for byte per topic
    (what test_determinism compares); the MCAP file itself also holds recording metadata.
    The files are read by the project's own record scanner (bag.input), several times
    faster than the mcap library's message iterator.
    """
    from aist_selfdiag.bag.input import mcap_raw_messages

    head = struct.Struct('<QQ').pack
    digests: dict[str, Any] = {}
    for f in sorted(Path(bag).glob('*.mcap')):
        for topic, (times, datas) in mcap_raw_messages(f).items():
            if not times:  # a channel without messages has no digest
                continue
            d = digests.get(topic)
            if d is None:
                d = digests[topic] = hashlib.sha256()
            update = d.update
            for t, data in zip(times, datas):
                update(head(t, len(data)) + data)
    return {t: d.hexdigest() for t, d in sorted(digests.items())}
