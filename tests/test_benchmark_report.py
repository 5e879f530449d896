"""benchmarks/report.py (`make benchmark`): regenerating RESULTS.md keeps what was measured by hand."""
import importlib.util
import types
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("benchmark_report", REPO / "benchmarks" / "report.py")
report = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(report)


def test_a_regenerated_results_file_keeps_the_blocks_measured_by_hand_and_drops_the_rest(tmp_path):
    path = tmp_path / "RESULTS.md"
    path.write_text("# old\n\n| a stale generated row |\n\n"
                    f"{report.HAND_BEGIN}\n### Paired against the code before\n| before | after |\n{report.HAND_END}\n")
    rows = [report.Row("Virtual bench", "marginal CPU per simulated second", [1.4, 1.5, 1.6], "ms", 1.0,
                       higher_is_better=False, fmt="{:,.3f}")]
    opts = types.SimpleNamespace(quick=False)
    for _ in range(2):  # twice: the block is neither lost nor doubled
        report.write_markdown(path, rows, {}, {}, "today", "0", "0", 60.0, opts)
    text = path.read_text()
    assert "stale generated row" not in text
    assert text.count("### Paired against the code before") == 1 and text.count(report.HAND_END) == 1
    assert "| marginal CPU per simulated second | 1.500 (1.400–1.600, n=3) ms | ≤ 1.000 ms | 1.50× | ❌ missed |" in text
