import os.path as osp

from setuptools import find_packages, setup


def read_version():
    namespace = {}
    with open(osp.join(osp.dirname(__file__), 'ssga_mmdet', 'version.py')) as f:
        exec(f.read(), namespace)
    return namespace['__version__']


setup(
    name='ssga_mmdet',
    version=read_version(),
    description='SSGA-Net (stepwise spatial global-local aggregation) for online '
                'video object detection, as an MMDetection 3.x plugin',
    long_description=open('README.md').read() if osp.exists('README.md') else '',
    long_description_content_type='text/markdown',
    packages=find_packages(include=['ssga_mmdet', 'ssga_mmdet.*']),
    python_requires='>=3.8',
    # Pinned to the combination measured to work together (shared DESIGN.md, section 4).
    # mmengine's own wheel asks for the GUI opencv-python; tools/setup_env.sh swaps it for
    # the headless build.
    install_requires=[
        'torch>=2.0',
        'mmcv>=2.0.0rc4,<2.2.0',
        'mmengine==0.10.7',
        'mmdet==3.3.0',
        'numpy<2.5',
        'opencv-python-headless<5',
        'pycocotools',
        'matplotlib',
        'tqdm',
    ],
    extras_require={'tests': ['pytest', 'pytest-timeout']},
    license='Apache-2.0',
    zip_safe=False,
)
