# Regenerates the malformed-input corpus in tests/corpus/ (run: python3 crates/io/tests/make_corpus.py).
import os, struct, zlib
R=os.path.join(os.path.dirname(os.path.abspath(__file__)), '../../../tests/corpus')
def w(rel, data):
    p=os.path.join(R,rel); os.makedirs(os.path.dirname(p),exist_ok=True)
    if isinstance(data,str): data=data.encode()
    open(p,'wb').write(data)
def hdr(fmt, n, props="property float x\nproperty float y\nproperty float z\n", extra=""):
    return f"ply\nformat {fmt} 1.0\nelement vertex {n}\n{props}{extra}end_header\n".encode()
def verts(k): return b''.join(struct.pack('<3f', i, i+0.5, -i) for i in range(k))
# --- ply
w('ply/truncated_body.ply', hdr('binary_little_endian',10)+verts(8))
w('ply/cut_mid_vertex.ply', hdr('binary_little_endian',3)+verts(3)[:12*2+5])
w('ply/lying_vertex_count.ply', hdr('ascii',5).decode()+"1.2345678 2.3456789 3.4567891\n"*3)
w('ply/wrong_property_count.ply', hdr('ascii',3).decode()+"1 2 3\n4 5\n7 8 9\n")
w('ply/unknown_property_type.ply', "ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float128 x\nproperty float y\nproperty float z\nend_header\n")
face_hdr="element face 2\nproperty list char int vertex_indices\n"
w('ply/negative_list_count.ply', hdr('binary_little_endian',3,extra=face_hdr)+verts(3)+struct.pack('<b3i',3,0,1,2)+struct.pack('<b',-3)+b'\0'*12)
w('ply/ascii_negative_list_count.ply', hdr('ascii',2,extra=face_hdr).decode()+"0 0 0\n1 1 1\n3 0 1 1\n-2 0 1\n")
w('ply/huge_vertex_count.ply', hdr('binary_little_endian',4294967296)+verts(1))
w('ply/overflow_vertex_count.ply', hdr('binary_little_endian',18446744073709551615)+verts(1))
w('ply/not_ply.ply', "PLX\nformat ascii 1.0\nelement vertex 0\nend_header\n")
w('ply/missing_end_header.ply', "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n")
w('ply/bad_ascii_value.ply', hdr('ascii',2).decode()+"1.0 2.0 3.0\n1.0 abc 3.0\n")
w('ply/no_z_property.ply', "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n")
w('ply/unknown_format.ply', "ply\nformat binary_middle_endian 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n")
# --- colmap
cams="# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n1 PINHOLE 8 6 10 10 4 3\n"
ih="# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n"
good_imgs=ih+"1 1 0 0 0 0 0 0 1 a.png\n1.5 2.5 -1\n2 1 0 0 0 1 0 0 1 b.png\n\n"
pts="# 3D point list\n"
def model(d, c=cams, i=good_imgs, p=pts, binary=False):
    w(f'colmap/{d}/cameras.txt', c); w(f'colmap/{d}/images.txt', i); w(f'colmap/{d}/points3D.txt', p)
model('wrong_param_count', c=cams+"2 PINHOLE 8 6 10 10 4\n")
model('unsupported_model', c=cams+"2 OPENCV 8 6 10 10 4 3 0.1 0.2 0 0\n")
model('zero_focal', c="1 SIMPLE_PINHOLE 8 6 0 4 3\n")
model('odd_lines', i=good_imgs+"3 1 0 0 0 2 0 0 1 c.png\n")
model('nan_pose', i=ih+"1 1 0 0 0 0 0 0 1 a.png\n\n2 1 0 0 0 nan 0 0 1 b.png\n\n")
model('zero_quaternion', i=ih+"1 0 0 0 0 0 0 0 1 a.png\n\n")
model('non_utf8_name', i=(ih+"1 1 0 0 0 0 0 0 1 a.png\n\n").encode()+b"2 1 0 0 0 0 0 0 1 b\xff\xfe.png\n\n")
model('unknown_camera', i=ih+"1 1 0 0 0 0 0 0 1 a.png\n\n2 1 0 0 0 0 0 0 9 b.png\n\n")
model('bad_points2d', i=ih+"1 1 0 0 0 0 0 0 1 a.png\n1 2 -1 4\n")
model('bad_track', p=pts+"5 0 0 1 255 0 0 0.5 1\n")
# binary: cameras.bin claiming 1000 cameras with 1 present
cb=struct.pack('<Q',1000)+struct.pack('<IiQQ4d',1,1,8,6,10,10,4,3)
w('colmap/truncated_binary/cameras.bin', cb)
w('colmap/truncated_binary/images.bin', struct.pack('<Q',0))
w('colmap/truncated_binary/points3D.bin', struct.pack('<Q',0))
# --- eth3d
png=None
def tiny_png():
    raw=b'\x00\x00\x00\x00'
    def chunk(t,d): return struct.pack('>I',len(d))+t+d+struct.pack('>I',zlib.crc32(t+d)&0xffffffff)
    return b'\x89PNG\r\n\x1a\n'+chunk(b'IHDR',struct.pack('>IIBBBBB',1,1,8,2,0,0,0))+chunk(b'IDAT',zlib.compress(raw))+chunk(b'IEND',b'')
def scene(d, imgs, files, i=good_imgs):
    w(f'eth3d/{d}/dslr_calibration_undistorted/cameras.txt', cams)
    w(f'eth3d/{d}/dslr_calibration_undistorted/images.txt', i)
    w(f'eth3d/{d}/dslr_calibration_undistorted/points3D.txt', pts)
    for f in files: w(f'eth3d/{d}/images/{f}', tiny_png())
scene('missing_image', None, ['a.png'])
scene('empty_scene', None, ['a.png'], i=ih)
w('eth3d/no_calibration/images/a.png', tiny_png())
scene('depth_mismatch', None, ['a.png','b.png'])
w('eth3d/depth_mismatch/ground_truth_depth/a.png', struct.pack('<42f', *([1.5]*42)))   # 7×6, camera says 8×6
w('eth3d/depth_mismatch/ground_truth_depth/b.png', struct.pack('<48f', *([2.5]*48)))   # right size
# --- mlp
def mlp(rows, name="scan.ply"):
    m="\n".join(" ".join(str(v) for v in r)+" " for r in rows)
    return f'<!DOCTYPE MeshLabDocument>\n<MeshLabProject>\n <MeshGroup>\n  <MLMesh label="{name}" filename="{name}">\n   <MLMatrix44>\n{m}\n</MLMatrix44>\n  </MLMesh>\n </MeshGroup>\n</MeshLabProject>\n'
I=[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]
w('mlp/scan.ply', hdr('binary_little_endian',2)+verts(2))
w('mlp/non_rigid.mlp', mlp([[1.1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]))
w('mlp/reflection.mlp', mlp([[1,0,0,0],[0,1,0,0],[0,0,-1,0],[0,0,0,1]]))
w('mlp/bad_last_row.mlp', mlp([[1,0,0,0],[0,1,0,0],[0,0,1,0],[0.5,0,0,1]]))
w('mlp/missing_scan.mlp', mlp(I, name="scan_missing.ply"))
w('mlp/wrong_matrix_count.mlp', mlp(I).replace("0 0 0 1 \n</MLMatrix44>", "0 0 0 \n</MLMatrix44>"))
w('mlp/no_meshgroup.mlp', '<!DOCTYPE MeshLabDocument>\n<MeshLabProject>\n <RasterGroup/>\n</MeshLabProject>\n')
# --- depth
w('depth/wrong_size.raw', struct.pack('<11f', *([1.0]*11)))   # 44 bytes; a 4×3 map needs 48
w('depth/truncated.pfm', b"Pf\n4 3\n-1\n"+struct.pack('<10f', *([1.0]*10)))
w('depth/colour.pfm', b"PF\n1 1\n-1\n"+struct.pack('<3f',1,2,3))
w('depth/bad_header.pfm', b"Pf\nfour 3\n-1\n"+struct.pack('<12f', *([1.0]*12)))
w('ply/ascii_huge_vertex_count.ply', hdr('ascii',4294967296).decode()+"1 2 3\n")
