"""Write gym_calvin/protocol/eval_chains.json: CALVIN's 1000 evaluation chains as our generator draws them.

.venv/bin/python scripts/write_eval_chains.py
"""

from gym_calvin.protocol.chains import CHAINS_FILE, write_chains_file

if __name__ == "__main__":
    write_chains_file()
    print(f"wrote {CHAINS_FILE}")
