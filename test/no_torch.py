"""Python code that makes `import torch` fail as it does where torch is not installed."""

NO_TORCH = '''
import sys


class NoTorch:
    """Finds nothing for torch: every import of it raises ModuleNotFoundError."""

    def find_spec(self, name, path=None, target=None):
        if name.partition('.')[0] == 'torch':
            raise ModuleNotFoundError(f'No module named {name!r}', name=name)
        return None


sys.meta_path.insert(0, NoTorch())
'''
