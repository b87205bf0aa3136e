"""isolation.orphan_ports: a Fast DDS port file nobody holds is told from one a process holds."""

from __future__ import annotations

from pathlib import Path

import pytest

from avc_bringup import isolation


def port_file(folder: Path, port_id: int, references: int, stored_id: int | None = None) -> Path:
    """A file with the PortNode fields isolation reads (the rest zero, as in a real one)."""
    data = bytearray(52400)
    node = isolation._PORT_NODE
    data[node + 8:node + 12] = references.to_bytes(4, 'little')
    data[node + 20:node + 24] = (port_id if stored_id is None else stored_id).to_bytes(4, 'little')
    path = folder / f'fastrtps_port{port_id}'
    path.write_bytes(bytes(data))
    return path


def test_orphans_are_the_port_files_with_no_reference(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(isolation, 'SHM', tmp_path)
    port_file(tmp_path, 16167, 0)
    port_file(tmp_path, 16169, 2)  # held by two processes (a killed one never releases)
    port_file(tmp_path, 16171, 0, stored_id=99)  # not the layout read: never called orphan
    (tmp_path / 'fastrtps_port16173_el').write_bytes(b'')
    (tmp_path / 'fastrtps_0123456789abcdef').write_bytes(bytes(1024))
    names = {p.name for p in tmp_path.iterdir()}
    assert isolation.orphan_ports(names) == {'fastrtps_port16167'}
    assert isolation.port_references(tmp_path / 'fastrtps_port16169') == 2
    assert isolation.port_references(tmp_path / 'fastrtps_port16171') is None
    assert isolation.port_references(tmp_path / 'missing') is None
    assert isolation.remove_shm({'fastrtps_port16167', 'fastrtps_port1'}) == ['fastrtps_port16167']
    assert not (tmp_path / 'fastrtps_port16167').exists()


@pytest.mark.parametrize('size', [0, 100])
def test_a_short_file_is_not_read_as_a_port(tmp_path, size: int) -> None:
    path = tmp_path / 'fastrtps_port7000'
    path.write_bytes(bytes(size))
    assert isolation.port_references(path) is None
