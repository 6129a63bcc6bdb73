"""ns-3 side of the radio benchmark: N static nodes broadcasting in one collision domain.

    python benchmarks/ns3/broadcast.py --model aloha --nodes 50 [--sim-time 60] [--seed 12345]

The scenario of ``benchmarks/cases.py broadcast``: N nodes placed uniformly at
random in a 30 m x 30 m x (10-30 m) box (every pair in range), each sending a
32-byte broadcast every 50 ms (20 Hz) from a random phase in [0, 50 ms), for
``--sim-time`` simulated seconds. Models:

* ``simple``: ``SimpleNetDevice`` on a ``SimpleChannel`` at 250 kb/s, where every
  frame reaches every other node and nothing collides (ns-3's kernel floor);
* ``aloha``: ``AlohaNoackNetDevice`` with ``HalfDuplexIdealPhy`` at 250 kb/s on a
  ``SingleModelSpectrumChannel`` with Friis loss, 0 dBm over 5 MHz of the 2.4 GHz ISM band
  spectrum model, thermal noise: pure ALOHA, half duplex, a frame is received if
  its SINR supports the PHY rate over the whole frame (the closest ns-3 model to
  cosim's radio).

The per-event code (the send chain and the receive counter) is C++ compiled by
cppyy, so ``Simulator::Run()`` never calls back into Python. Prints one JSON line
with the fields ``benchmarks/run.py --ns3`` reads. Needs the ns-3 wheel
(``pip install ns3==3.44.post0``; ``benchmarks/ns3_side_by_side.sh`` makes a venv
with it). GPL ns-3 is only ever run beside cosim, never imported by it.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time

MODELS = ("simple", "aloha")
PAYLOAD_BYTES = 32
RATE_HZ = 20.0
DATA_RATE_BPS = 250_000
TX_POWER_W = 1e-3  # 0 dBm
BOX_M = (30.0, 30.0, 10.0, 30.0)  # x side, y side, z from, z to

SCENARIO_CPP = r"""
#include "ns3/core-module.h"
#include "ns3/mobility-module.h"
#include "ns3/network-module.h"
#include "ns3/spectrum-module.h"

namespace cosim_ns3
{
using namespace ns3;

uint64_t g_sent = 0;
uint64_t g_received = 0;

bool Count(Ptr<NetDevice>, Ptr<const Packet>, uint16_t, const Address&)
{
    ++g_received;
    return true;
}

void SendEvery(Ptr<NetDevice> dev, uint32_t bytes, Time period)
{
    dev->Send(Create<Packet>(bytes), dev->GetBroadcast(), 0x0800);
    ++g_sent;
    Simulator::Schedule(period, &SendEvery, dev, bytes, period);
}

void Place(NodeContainer nodes, double xSide, double ySide, double zLow, double zHigh)
{
    Ptr<UniformRandomVariable> u = CreateObject<UniformRandomVariable>();
    Ptr<ListPositionAllocator> where = CreateObject<ListPositionAllocator>();
    for (uint32_t i = 0; i < nodes.GetN(); ++i)
    {
        where->Add(Vector(u->GetValue(0, xSide), u->GetValue(0, ySide), u->GetValue(zLow, zHigh)));
    }
    MobilityHelper mobility;
    mobility.SetPositionAllocator(where);
    mobility.SetMobilityModel("ns3::ConstantPositionMobilityModel");
    mobility.Install(nodes);
}

NetDeviceContainer SimpleDevices(NodeContainer nodes, uint64_t rateBps)
{
    SimpleNetDeviceHelper helper;
    helper.SetDeviceAttribute("DataRate", DataRateValue(DataRate(rateBps)));
    return helper.Install(nodes);
}

NetDeviceContainer AlohaDevices(NodeContainer nodes, uint64_t rateBps, double txPowerW)
{
    Ptr<SpectrumChannel> channel = SpectrumChannelHelper::Default().Create();  // Friis, speed of light
    SpectrumValue5MhzFactory spectrum;  // 2.4 GHz ISM band, 5 MHz channels (ism-spectrum-value-helper.h)
    AdhocAlohaNoackIdealPhyHelper helper;
    helper.SetChannel(channel);
    helper.SetTxPowerSpectralDensity(spectrum.CreateTxPowerSpectralDensity(txPowerW, 1));
    helper.SetNoisePowerSpectralDensity(spectrum.CreateConstant(1.380649e-23 * 290.0));  // kT, W/Hz
    helper.SetPhyAttribute("Rate", DataRateValue(DataRate(rateBps)));
    return helper.Install(nodes);
}

void StartSending(NetDeviceContainer devices, uint32_t bytes, double rateHz)
{
    Ptr<UniformRandomVariable> phase = CreateObject<UniformRandomVariable>();
    Time period = Seconds(1.0 / rateHz);
    for (uint32_t i = 0; i < devices.GetN(); ++i)
    {
        Ptr<NetDevice> dev = devices.Get(i);
        dev->SetReceiveCallback(MakeCallback(&Count));
        Simulator::Schedule(Seconds(phase->GetValue(0.0, 1.0 / rateHz)), &SendEvery, dev, bytes, period);
    }
}
}  // namespace cosim_ns3
"""


def run(model: str, nodes: int, sim_time_s: float, seed: int) -> dict[str, object]:
    """Build and run one case; the JSON record of ``benchmarks/run.py --ns3``."""
    if model not in MODELS:
        raise ValueError(f"--model must be one of {MODELS}, got {model!r}")
    if nodes < 2 or not sim_time_s > 0:
        raise ValueError(f"need --nodes >= 2 and --sim-time > 0, got {nodes} and {sim_time_s}")
    t0 = time.perf_counter()
    import cppyy  # type: ignore[import-not-found]  # both come with the ns3 wheel
    from ns import ns  # type: ignore[import-not-found]  # 7-13 s: cling parses the ns-3 headers

    import_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    cppyy.cppdef(SCENARIO_CPP)
    scenario = cppyy.gbl.cosim_ns3
    ns.RngSeedManager.SetSeed(seed)
    ns.RngSeedManager.SetRun(1)
    container = ns.NodeContainer()
    container.Create(nodes)
    scenario.Place(container, *BOX_M)
    if model == "simple":
        devices = scenario.SimpleDevices(container, DATA_RATE_BPS)
    else:
        devices = scenario.AlohaDevices(container, DATA_RATE_BPS, TX_POWER_W)
    scenario.StartSending(devices, PAYLOAD_BYTES, RATE_HZ)
    ns.Simulator.Stop(ns.Seconds(sim_time_s))
    setup_s = time.perf_counter() - t0
    wall0, cpu0 = time.perf_counter(), time.process_time()
    ns.Simulator.Run()
    run_s, run_cpu_s = time.perf_counter() - wall0, time.process_time() - cpu0
    events = int(ns.Simulator.GetEventCount())
    ns.Simulator.Destroy()
    return {
        "model": model, "nodes": nodes, "sim_time_s": sim_time_s, "seed": seed,
        "ns3_version": _ns3_version(), "payload_bytes": PAYLOAD_BYTES, "rate_hz": RATE_HZ,
        "import_s": import_s, "setup_s": setup_s, "run_s": run_s, "run_cpu_s": run_cpu_s,
        "events": events, "tx_frames": int(scenario.g_sent), "rx_frames": int(scenario.g_received),
        "max_rss_MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def _ns3_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("ns3")
    except PackageNotFoundError:
        return "unknown"


def main(argv: list[str] | None = None) -> int:
    """Parse the options, run the case, print its JSON line."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", choices=MODELS, required=True)
    p.add_argument("--nodes", type=int, required=True)
    p.add_argument("--sim-time", type=float, default=60.0, help="simulated seconds (default 60)")
    p.add_argument("--seed", type=int, default=12345)
    a = p.parse_args(argv)
    try:
        record = run(a.model, a.nodes, a.sim_time, a.seed)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(record), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
